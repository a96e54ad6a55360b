"""The BEVFusion-style camera + LiDAR model with input skipping (see `mjp_model.MJPModel`).

Top-level submodules of the assembled model carry fixed names, because FLOP and latency
breakdowns are reported per module under these names:

    predictor, index_multiplier, camera_backbone, view_transform,
    voxel_encoder, sparse_encoder, fuser, bev_encoder, head
"""
