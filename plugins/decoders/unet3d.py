"""A small 3D U-Net from a lifted volume to occupancy logits, upsampling a coarse lifted grid.

The U-Net works at the lifted grid's side D; the last step reaches the output side R = D * f
either by predicting the f^3 child voxels of each voxel at once (``shuffle``: cheap, the CPU
default) or by trilinear upsampling and convolving at each doubling (``trilinear``: smoother).
"""

from __future__ import annotations

from typing import Callable, Literal, Optional

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Conv3d, Decoder, Params, PipelineError, hookimpl, unfold_children, upsampled


class UNet3dParams(Params):
    resolution: Optional[Literal[16, 32, 64, 128]] = Field(None, description="output grid; default: data.resolution")
    channels: list[int] = Field(default_factory=lambda: [32, 64, 128], min_length=1,
                                description="channels per level; level l works at side D / 2^l")
    upsample: Literal["shuffle", "trilinear"] = Field("shuffle", description="how the lifted side D reaches R")
    head_channels: int = Field(8, ge=1, description="channels of each trilinear doubling")
    depth: int = Field(1, ge=1, le=4, description="3x3x3 convolutions per level, on the way down and up")
    batch_norm: bool = True
    group_norm: int = Field(0, ge=0, description="in place of batch norm, group norm in this many groups (0: none): "
                            "statistics of each sample alone, so training and evaluation normalise alike whatever "
                            "a batch holds (its number of views); every level's channels must divide by it")


Norm = Optional[Callable[[int], nn.Module]]


def _block(cin: int, cout: int, norm: Norm, stride: int = 1, depth: int = 1) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(depth):
        layers.append(
            Conv3d(cin if i == 0 else cout, cout, 3, stride=stride if i == 0 else 1, padding=1, bias=norm is None)
        )
        layers += [norm(cout)] if norm is not None else []
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _norm(params: UNet3dParams, widths: list[int]) -> Norm:
    groups = params.group_norm
    if not groups:
        return nn.BatchNorm3d if params.batch_norm else None
    if not params.batch_norm:
        raise PipelineError("decoder 'unet3d': group_norm takes batch norm's place; leave batch_norm true with it")
    odd = [c for c in widths if c % groups]
    if odd:
        raise PipelineError(f"decoder 'unet3d': group_norm {groups} needs channels that divide by it; "
                            f"{', '.join(map(str, odd))} do not")
    return lambda channels: nn.GroupNorm(groups, channels)


class UNet3dDecoder(Decoder):
    name = "unet3d"
    summary = "small 3D U-Net with skips on a lifted volume; shuffle or trilinear upsampling to R"
    Params = UNet3dParams
    takes = frozenset({"volume"})
    # head_input served the lift fuser's retired interval_resolution; a 3x3x3 shuffle head
    # (head_kernel 3) was tried and not kept (docs/experiments.md).
    retired = {"head_input": False, "head_kernel": 1}

    def __init__(self, params: UNet3dParams, ctx: BuildContext):
        super().__init__()
        self.resolution = params.resolution or ctx.resolution
        d = ctx.input.size[0]
        ch, depth = params.channels, params.depth
        factor = self.resolution // d
        if factor * d != self.resolution or factor & (factor - 1):
            raise PipelineError(
                f"decoder 'unet3d': the lifted side {d} must be the resolution {self.resolution} "
                "divided by a power of two"
            )
        if d % 2 ** (len(ch) - 1):
            raise PipelineError(
                f"decoder 'unet3d': {len(ch)} levels need a lifted side divisible by {2 ** (len(ch) - 1)}, got {d}"
            )
        self.factor, self.upsample = factor, params.upsample
        head = [params.head_channels] if params.upsample == "trilinear" else []
        norm = _norm(params, ch + head)
        self.down = nn.ModuleList(
            [_block(ctx.input.channels, ch[0], norm, depth=depth)]
            + [_block(cin, cout, norm, stride=2, depth=depth) for cin, cout in zip(ch[:-1], ch[1:])]
        )
        self.up = nn.ModuleList(
            _block(ch[level + 1] + ch[level], ch[level], norm, depth=depth) for level in reversed(range(len(ch) - 1))
        )
        if params.upsample == "shuffle":
            self.head = Conv3d(ch[0], factor**3, 1)
        else:
            doublings = factor.bit_length() - 1
            widths = [ch[0]] + [params.head_channels] * doublings
            self.head = nn.Sequential(
                *(
                    m
                    for cin, cout in zip(widths[:-1], widths[1:])
                    for m in (nn.Upsample(scale_factor=2, mode="trilinear"), _block(cin, cout, norm))
                ),
                Conv3d(widths[-1], 1, 3, padding=1),
            )

    def forward(self, fused: torch.Tensor) -> torch.Tensor:
        x, skips = fused, []
        for block in self.down:
            x = block(x)
            skips.append(x)
        for block, skip in zip(self.up, reversed(skips[:-1])):
            x = block(torch.cat([upsampled(x), skip], dim=1))
        x = self.head(x)
        return unfold_children(x, self.factor) if self.upsample == "shuffle" else x.squeeze(1)


@hookimpl
def recon_stages():
    return [UNet3dDecoder]
