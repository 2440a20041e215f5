"""The paper's decoder: a vector through two linear layers to an 8^3 x 32 volume, then Conv3d
blocks with x2 upsampling (32 -> 16 -> 8 -> 4 channels) and a last Conv3d to one logit per voxel."""

from __future__ import annotations

import math
from typing import Literal, Optional

import torch
from pydantic import Field
from torch import nn

from recon.core import (
    BuildContext,
    Conv3d,
    Decoder,
    Params,
    PipelineError,
    UpsamplingSequential,
    hookimpl,
    unfold_children,
)


class Conv3dParams(Params):
    resolution: Optional[Literal[16, 32, 64, 128]] = Field(None, description="output grid; default: data.resolution")
    hidden: int = Field(2048, ge=1, description="width of the first linear layer")
    base: int = Field(8, description="side of the volume the linear layers produce")
    channels: list[int] = Field(default_factory=lambda: [32, 16, 8, 4], min_length=2)
    dropout: float = Field(0.3, ge=0, lt=1, description="after each linear layer and each Conv3d block")
    batch_norm: bool = True
    upsample: Literal["nearest", "trilinear", "shuffle"] = Field(
        "nearest",
        description="how each doubling upsamples; shuffle: nearest, but the last doubling is the last "
        "convolution's 8 channels read as each voxel's children, so nothing runs at the output side",
    )


class Conv3dDecoder(Decoder):
    name = "conv3d"
    summary = "the paper's Linear F->2048->8^3*32, then Conv3d 32->16->8->4->1 with x2 upsampling"
    Params = Conv3dParams
    takes = frozenset({"vector"})

    def __init__(self, params: Conv3dParams, ctx: BuildContext):
        super().__init__()
        self.resolution = params.resolution or ctx.resolution
        ups = math.log2(self.resolution / params.base)
        if ups != int(ups) or ups < 0:
            raise PipelineError(
                f"decoder 'conv3d': resolution {self.resolution} is not base {params.base} times a power of two"
            )
        shuffle = params.upsample == "shuffle"
        if shuffle and not ups:
            raise PipelineError(f"decoder 'conv3d': upsample 'shuffle' needs a resolution above base {params.base}")
        ups, mode = int(ups) - shuffle, "nearest" if shuffle else params.upsample
        self.shuffle = shuffle
        ch = params.channels
        self.base, self.c0 = params.base, ch[0]
        self.fc = nn.Sequential(
            nn.Linear(ctx.input.channels, params.hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(params.dropout),
            nn.Linear(params.hidden, ch[0] * params.base**3),
            nn.ReLU(inplace=True),
            nn.Dropout(params.dropout),
        )
        blocks: list[nn.Module] = []
        # The upsamplings go to the last blocks, so the coarse volume keeps its channels longest;
        # more upsamplings than blocks (128^3) are done before the last convolution.
        n = len(ch) - 1
        for i, (cin, cout) in enumerate(zip(ch[:-1], ch[1:])):
            if i >= n - ups:
                blocks.append(nn.Upsample(scale_factor=2, mode=mode))
            blocks += [Conv3d(cin, cout, 3, padding=1, bias=not params.batch_norm)]
            blocks += [nn.BatchNorm3d(cout)] if params.batch_norm else []
            blocks += [nn.ReLU(inplace=True), nn.Dropout3d(params.dropout)]
        blocks += [nn.Upsample(scale_factor=2, mode=mode)] * max(0, ups - n)
        blocks.append(Conv3d(ch[-1], 8 if shuffle else 1, 3, padding=1))
        self.conv = UpsamplingSequential(*blocks)

    def forward(self, fused: torch.Tensor) -> torch.Tensor:
        x = self.fc(fused).view(-1, self.c0, self.base, self.base, self.base)
        x = self.conv(x)
        return unfold_children(x, 2) if self.shuffle else x.squeeze(1)


@hookimpl
def recon_stages():
    return [Conv3dDecoder]
