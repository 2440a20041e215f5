"""A third-party recon plugin: the ``median`` fuser and the ``example_median_cpu`` pipeline.

Written against ``recon.core`` alone, as every plugin should be: the stage base class, the
parameters base, the feature spec and the hook marker all come from there.
"""

from __future__ import annotations

from pathlib import Path

import torch
from pydantic import Field

from recon.core import BuildContext, FeatureSpec, Fuser, FusionOutput, Params, hookimpl

_FUSED = {"pooled": "vector", "volumetric": "volume"}


class MedianParams(Params):
    # Every parameter is validated: a typo in a pipeline file is an error, not a silent default.
    trim: int = Field(0, ge=0, description="views dropped at each end before the median is taken (0: plain median)")


class MedianFuser(Fuser):
    """The per-element median over the views: robust to one view that is badly off (an occluder)."""

    name = "median"
    summary = "element-wise median over views (vectors or volumes); robust to an outlying view"
    Params = MedianParams
    takes = frozenset(_FUSED)  # what the builder checks against the encoder's output

    def __init__(self, params: MedianParams, ctx: BuildContext):
        super().__init__()
        self.trim = params.trim
        self.out_spec = FeatureSpec(_FUSED[ctx.input.kind], ctx.input.channels, ctx.input.size)

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        ordered = features.sort(dim=1).values
        v = ordered.shape[1]
        keep = ordered[:, self.trim: v - self.trim] if v > 2 * self.trim else ordered
        b = features.shape[0]
        return FusionOutput(keep.median(dim=1).values, features.new_full((b, v), 1.0 / v))


@hookimpl
def recon_stages():
    return [MedianFuser]


@hookimpl
def recon_pipelines():
    return {"example_median_cpu": str(Path(__file__).with_name("example_median_cpu.yaml"))}
