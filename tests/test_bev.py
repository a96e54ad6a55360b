"""ConvFuser and SECOND + SECONDFPN: shapes, channel counts and layer structure."""

from __future__ import annotations

import torch
from torch import nn

from mjpbench.model.bev import SECOND, BEVEncoder, ConvFuser, SECONDFPN


def test_fuser_concatenates_then_convolves():
    fuser = ConvFuser((3, 5), 7).eval()
    cam, lidar = torch.randn(2, 3, 8, 8), torch.randn(2, 5, 8, 8)
    out = fuser(cam, lidar)
    assert out.shape == (2, 7, 8, 8) and out.min() >= 0
    assert fuser.net[0].weight.shape == (7, 8, 3, 3)
    # swapping which modality carries information changes the output: both inputs are used
    assert not torch.allclose(fuser(cam, torch.zeros_like(lidar)), out)


def test_second_stage_strides_and_conv_count():
    second = SECOND(16, (8, 12), (5, 5), (1, 2))
    outs = second(torch.randn(1, 16, 16, 16))
    assert [o.shape for o in outs] == [torch.Size([1, 8, 16, 16]), torch.Size([1, 12, 8, 8])]
    convs = [m for m in second.modules() if isinstance(m, nn.Conv2d)]
    assert len(convs) == 12  # (1 strided + 5) per stage
    assert convs[6].stride == (2, 2)


def test_fpn_brings_stages_to_first_resolution_and_splits_channels():
    fpn = SECONDFPN((8, 12), 20, (1, 2))
    out = fpn([torch.randn(1, 8, 16, 16), torch.randn(1, 12, 8, 8)])
    assert out.shape == (1, 20, 16, 16)
    assert isinstance(fpn.deblocks[0][0], nn.Conv2d) and fpn.deblocks[0][0].kernel_size == (1, 1)
    assert isinstance(fpn.deblocks[1][0], nn.ConvTranspose2d) and fpn.deblocks[1][0].stride == (2, 2)


def test_bev_encoder_paper_sizes():
    enc = BEVEncoder(256, (128, 256), (5, 5), 512)
    out = enc(torch.randn(1, 256, 32, 32))
    assert out.shape == (1, 512, 32, 32)
