"""Dense BEV stages: `ConvFuser` (model name `fuser`) and `BEVEncoder` = SECOND + SECONDFPN
(model name `bev_encoder`), sized as in BEVFusion's nuScenes configs.

BEVFusion (configs/nuscenes/default.yaml): ConvFuser [80, 256] -> 256; SECOND in 256, out
[128, 256], layers [5, 5], strides [1, 2]; SECONDFPN in [128, 256], out [256, 256], upsample
strides [1, 2] with a 1x1 conv for the stride-1 branch, concatenated to 512 channels.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn


def _conv_bn_relu(cin: int, cout: int, stride: int = 1) -> list[nn.Module]:
    # bias=False: BatchNorm right after makes a conv bias redundant (as in mmdet3d).
    return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True)]


class ConvFuser(nn.Module):
    """Concatenate camera and LiDAR BEV maps (B, C_i, H, W) and mix them with a 3x3 conv."""

    def __init__(self, in_channels: Sequence[int], out_channels: int) -> None:
        super().__init__()
        self.in_channels = tuple(in_channels)
        self.net = nn.Sequential(
            nn.Conv2d(sum(self.in_channels), out_channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )

    def forward(self, camera_bev: Tensor, lidar_bev: Tensor) -> Tensor:
        return self.net(torch.cat([camera_bev, lidar_bev], dim=1))


class SECOND(nn.Module):
    """Two dense stages; stage k: a strided 3x3 conv then `layers[k]` 3x3 convs."""

    def __init__(self, in_channels: int, out_channels: Sequence[int], layers: Sequence[int], strides: Sequence[int] = (1, 2)) -> None:
        super().__init__()
        if not len(out_channels) == len(layers) == len(strides):
            raise ValueError("SECOND: out_channels, layers and strides must have the same length")
        blocks = []
        cin = in_channels
        for cout, n, s in zip(out_channels, layers, strides):
            mods = _conv_bn_relu(cin, cout, s)
            for _ in range(n):
                mods += _conv_bn_relu(cout, cout)
            blocks.append(nn.Sequential(*mods))
            cin = cout
        self.blocks = nn.ModuleList(blocks)
        self.strides = tuple(strides)

    def forward(self, x: Tensor) -> list[Tensor]:
        outs = []
        for block in self.blocks:
            x = block(x)
            outs.append(x)
        return outs


class SECONDFPN(nn.Module):
    """Bring every SECOND stage back to the first stage's resolution and concatenate.

    Each stage contributes `out_channels // n_stages` channels. A stage at cumulative stride s
    relative to the first is upsampled by a stride-s transposed conv (kernel s); the stride-1 stage
    uses a 1x1 conv (BEVFusion's `use_conv_for_no_stride`).
    """

    def __init__(self, in_channels: Sequence[int], out_channels: int, strides: Sequence[int] = (1, 2)) -> None:
        super().__init__()
        n = len(in_channels)
        if out_channels % n:
            raise ValueError(f"SECONDFPN: out_channels {out_channels} must divide by the {n} stages")
        per = out_channels // n
        cumulative = 1
        deblocks = []
        for cin, s in zip(in_channels, strides):
            cumulative *= s
            up = cumulative // strides[0]
            conv: nn.Module
            if up == 1:
                conv = nn.Conv2d(cin, per, 1, bias=False)
            else:
                conv = nn.ConvTranspose2d(cin, per, up, stride=up, bias=False)
            deblocks.append(nn.Sequential(conv, nn.BatchNorm2d(per, eps=1e-3, momentum=0.01), nn.ReLU(inplace=True)))
        self.deblocks = nn.ModuleList(deblocks)

    def forward(self, feats: Sequence[Tensor]) -> Tensor:
        return torch.cat([d(f) for d, f in zip(self.deblocks, feats)], dim=1)


class BEVEncoder(nn.Module):
    """SECOND + SECONDFPN: (B, fused, H, W) -> (B, fpn_channels, H, W)."""

    def __init__(self, in_channels: int, second_channels: Sequence[int], second_layers: Sequence[int], fpn_channels: int, strides: Sequence[int] = (1, 2)) -> None:
        super().__init__()
        self.backbone = SECOND(in_channels, second_channels, second_layers, strides)
        self.neck = SECONDFPN(second_channels, fpn_channels, strides)
        self.out_channels = fpn_channels

    def forward(self, x: Tensor) -> Tensor:
        return self.neck(self.backbone(x))
