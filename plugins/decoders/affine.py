"""A one-channel volume read as occupancy through a fixed affine map, for non-learned pipelines (a visual hull).

The volume's values (0/1 for a carved hull, view agreement for a mean) become logits
``scale * (value - level)``, so ``sigmoid(logit) >= 0.5`` is exactly ``value >= level``.
"""

from __future__ import annotations

from typing import Literal, Optional

import torch
from pydantic import Field

from recon.core import BuildContext, Decoder, Params, PipelineError, hookimpl


class AffineParams(Params):
    resolution: Optional[Literal[16, 32, 64, 128]] = Field(None, description="output grid; default: data.resolution")
    level: float = Field(0.5, description="the value at which a voxel turns occupied")
    scale: float = Field(40.0, gt=0, description="logit per unit of value; 40 puts 0 and 1 at about -/+20")


class AffineDecoder(Decoder):
    name = "affine"
    # its name until 0.1: it never was the identity
    aliases = ("identity",)
    summary = "a 1-channel volume at the output resolution as logits scale*(value-level); nothing learnt"
    Params = AffineParams
    takes = frozenset({"volume"})

    def __init__(self, params: AffineParams, ctx: BuildContext):
        super().__init__()
        self.resolution = params.resolution or ctx.resolution
        given = ctx.input
        if given.channels != 1 or given.size[0] != self.resolution:
            raise PipelineError(
                f"decoder 'affine' reads a 1-channel volume at the output resolution {self.resolution}, "
                f"but its fuser gives {given.describe()}; set the fuser's resolution (and a single statistic)"
            )
        self.level, self.scale = params.level, params.scale

    def forward(self, fused: torch.Tensor) -> torch.Tensor:
        return (fused.squeeze(1) - self.level) * self.scale


@hookimpl
def recon_stages():
    return [AffineDecoder]
