"""Camera branch: DeiT backbone with token keep masks and the LSS view transform."""

from mjpbench.model.camera.deit import DeiT, explicit_attention
from mjpbench.model.camera.frustum import depth_values, token_frustum_points, token_pixel_centres
from mjpbench.model.camera.lss import LiftGeometry, LSSTransform, bev_cell_index

__all__ = [
    "DeiT",
    "explicit_attention",
    "LSSTransform",
    "LiftGeometry",
    "bev_cell_index",
    "depth_values",
    "token_frustum_points",
    "token_pixel_centres",
]
