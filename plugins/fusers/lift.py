"""Camera-aware lifting: each view's feature map is extruded along its viewing axis into a voxel
grid, and the views are fused per voxel.

Each voxel samples each view's map where its centre projects (``recon.core.geometry.lift``), so
the map and the grid may have any sizes, and the only geometry is the geometry module's: a
perspective camera changes nothing here.
"""

from __future__ import annotations

from typing import Literal, Optional

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Conv3d, FeatureSpec, FusionOutput, Fuser, Params, PipelineError, ShapeError, hookimpl
from recon.core.geometry import VIEW_NAMES, lift

Statistic = Literal["mean", "max", "min", "attention"]
# min and max by value and index: their backward is one scatter, where amin/amax's compares every
# view with the result (measured 2x slower for a whole min/max/mean fusion step).
_REDUCE = {"mean": lambda v: v.mean(dim=1), "max": lambda v: v.max(dim=1).values, "min": lambda v: v.min(dim=1).values}


class LiftParams(Params):
    resolution: Optional[int] = Field(None, ge=2, description="side R' of the lifted grid; default: data.resolution")
    fusion: list[Statistic] = Field(
        default_factory=lambda: ["mean", "max"], min_length=1,
        description="per-voxel statistics over views, concatenated; attention: learned per-voxel softmax over views",
    )
    channels: Optional[int] = Field(None, ge=1, description="1x1x1 projection of the statistics to C'; none: keep them")
    sampling: Literal["bilinear", "nearest"] = "bilinear"


def _without_camera(views) -> list[str]:
    return [v for v in views if v not in VIEW_NAMES]


def _no_camera_message(views: list[str]) -> str:
    return (f"view(s) {', '.join(views)} have no camera in the geometry's table (it knows {', '.join(VIEW_NAMES)}); "
            "lifting needs known cameras, and a dataset's perspective cameras (R2N2's) are not supported yet: "
            "use a pooled encoder with view_attention for such views")


class LiftFuser(Fuser):
    name = "lift"
    summary = "extrudes each view's map along its camera axis (grid_sample), fuses per voxel over any views"
    Params = LiftParams
    takes = frozenset({"spatial"})

    def __init__(self, params: LiftParams, ctx: BuildContext):
        super().__init__()
        unknown = _without_camera(ctx.views)
        if unknown:
            raise PipelineError(f"fuser 'lift' at model.fuser: {_no_camera_message(unknown)}")
        self.resolution = params.resolution or ctx.resolution
        self.fusion = tuple(params.fusion)
        self.sampling = params.sampling
        c = ctx.input.channels
        r = self.resolution
        # A voxel's attention score is a linear function of its lifted features, so it is the
        # lifted score of the map: scored in 2D, at h*w rather than R^3 points per view.
        self.score = nn.Conv2d(c, 1, 1) if "attention" in self.fusion else None
        stacked = c * len(self.fusion)
        self.project = Conv3d(stacked, params.channels, 1) if params.channels else None
        self.out_spec = FeatureSpec("volume", params.channels or stacked, (r,))

    def lift(self, features: torch.Tensor, views: tuple[str, ...]) -> torch.Tensor:
        """Per-view maps ``[B, V, C, h, w]`` to per-view volumes ``[B, V, C, R', R', R']``."""
        unknown = _without_camera(views)
        if unknown:
            raise ShapeError(f"fuser 'lift': {_no_camera_message(unknown)}")
        return torch.stack([lift(features[:, i], name, self.resolution, self.sampling) for i, name in enumerate(views)], dim=1)

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        volumes = self.lift(features, views)
        stats, weights = [], None
        for statistic in self.fusion:
            if statistic == "attention":
                scores = self.lift(self.score(features.flatten(0, 1)).unflatten(0, features.shape[:2]), views)
                weights = scores.softmax(dim=1)  # [B, V, 1, R', R', R']
                stats.append((volumes * weights).sum(dim=1))
                weights = weights.squeeze(2)
            else:
                stats.append(_REDUCE[statistic](volumes))
        fused = torch.cat(stats, dim=1) if len(stats) > 1 else stats[0]
        if self.project is not None:
            fused = self.project(fused)
        return FusionOutput(fused, weights)


@hookimpl
def recon_stages():
    return [LiftFuser]
