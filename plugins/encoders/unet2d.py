"""A small 2D U-Net as a view encoder: a feature map per view at a chosen stride, fast on a CPU.

Made for lifting fusers, which need maps that keep where things are in the image: the skips
bring the fine levels' detail back up to the output stride.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from recon.core import (
    BuildContext,
    Encoder,
    FeatureSpec,
    Params,
    hookimpl,
)


class UNet2dParams(Params):
    channels: list[int] = Field(default_factory=lambda: [16, 32, 64, 128], min_length=1,
                                description="channels per level; level l works at stride 2^l")
    stride: int = Field(2, ge=1, description="stride of the output map: a power of two, at most 2^(levels-1)")
    out_channels: int = Field(32, ge=1, description="channels C of the output map")
    batch_norm: bool = True
    image: bool = Field(False, description="append each view's RGB, averaged to the map's size, as 3 more channels "
                        "after the learned ones (what a photo-consistency statistic compares)")
    context: bool = Field(False, description="the deepest level of each view also reads the mean over the views of "
                          "their pooled deepest features (1x1, residual): each view's maps then know the others")
    @model_validator(mode="after")
    def _stride(self) -> "UNet2dParams":
        deepest = 2 ** (len(self.channels) - 1)
        if self.stride & (self.stride - 1) or self.stride > deepest:
            raise ValueError(
                f"stride must be a power of two up to {deepest} for {len(self.channels)} levels, got {self.stride}"
            )
        return self


def _block(cin: int, cout: int, batch_norm: bool, stride: int = 1) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(2):
        layers.append(
            nn.Conv2d(cin if i == 0 else cout, cout, 3, stride=stride if i == 0 else 1, padding=1, bias=not batch_norm)
        )
        layers += [nn.BatchNorm2d(cout)] if batch_norm else []
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class UNet2dEncoder(Encoder):
    name = "unet2d"
    summary = "small 2D U-Net with skips; a C-channel map per view at stride 1-2^(levels-1)"
    Params = UNet2dParams
    # Each view reading what the views see along its rays, lifted through their cameras, was tried
    # and not kept (docs/experiments.md).
    retired = {"exchange": False}

    def __init__(self, params: UNet2dParams, ctx: BuildContext):
        super().__init__()
        ch = params.channels
        self.down = nn.ModuleList(
            [_block(3, ch[0], params.batch_norm)]
            + [_block(cin, cout, params.batch_norm, stride=2) for cin, cout in zip(ch[:-1], ch[1:])]
        )
        self.out_level = params.stride.bit_length() - 1
        # Up the levels from the deepest to the output's, each joining its skip.
        self.up = nn.ModuleList(
            _block(ch[level + 1] + ch[level], ch[level], params.batch_norm)
            for level in reversed(range(self.out_level, len(ch) - 1))
        )
        self.head = nn.Conv2d(ch[self.out_level], params.out_channels, 1)
        # A view's depths are what it cannot see: how deep a flat face runs, the pose of the whole
        # object, which the other views show. Their mean is symmetric in the views and takes any number.
        self.context = nn.Conv2d(2 * ch[-1], ch[-1], 1) if params.context else None
        size = ctx.image_size
        for _ in range(self.out_level):
            size = -(-size // 2)  # a 3x3 convolution of stride 2 and padding 1
        self.image = params.image
        self.out_spec = FeatureSpec("spatial", params.out_channels + 3 * self.image, (size, size))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, v = images.shape[:2]
        x = images.flatten(0, 1)
        skips = []
        for block in self.down:
            x = block(x)
            skips.append(x)
        if self.context is not None:
            shared = x.mean(dim=(2, 3)).unflatten(0, (b, v)).mean(dim=1, keepdim=True)  # [B, 1, C]
            shared = shared.expand(b, v, -1).flatten(0, 1)[:, :, None, None].expand_as(x)
            x = F.relu(x + self.context(torch.cat([x, shared], dim=1)))
        for block, skip in zip(self.up, reversed(skips[self.out_level : -1])):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
        out = self.head(x)
        if self.image:
            out = torch.cat([out, F.adaptive_avg_pool2d(images.flatten(0, 1), out.shape[-2:]).to(out.dtype)], dim=1)
        return out.unflatten(0, (b, v))


@hookimpl
def recon_stages():
    return [UNet2dEncoder]
