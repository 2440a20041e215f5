"""Pix2Vox's context-aware fusion (Xie et al., ICCV 2019): each view scores every voxel of its own
coarse volume from its raw features, the scores are a softmax over views per voxel, and the fused
volume is the score-weighted sum of the views' coarse volumes.

Takes per-view volumes ``[B, V, C, D, D, D]`` whose last channel is the coarse volume (a probability)
and the rest its features; gives the fused probability volume ``[B, 1, D, D, D]``. The score of a view
depends only on that view, so any number and order of views is served.

The scoring network is the authors' published Pix2Vox one, a plain chain of 3D convolutions
(9 -> 16 -> 8 -> 4 -> 2 -> 1). ``multiscale`` feeds the last layer every level concatenated
(16 + 8 + 4 + 2 = 30 channels), the idea of Pix2Vox++'s multi-scale fusion.
"""

from __future__ import annotations

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, Conv3d, FeatureSpec, Fuser, FusionOutput, Params, hookimpl


class ContextAwareParams(Params):
    channels: list[int] = Field(default_factory=lambda: [16, 8, 4, 2], min_length=1,
                                description="widths of the score convolutions; all are concatenated into the last")
    multiscale: bool = Field(False, description="the score layer reads every level concatenated, not only the last")
    negative_slope: float = Field(0.2, ge=0, description="of the LeakyReLUs")


def _block(cin: int, cout: int, slope: float) -> nn.Sequential:
    return nn.Sequential(Conv3d(cin, cout, 3, padding=1), nn.BatchNorm3d(cout), nn.LeakyReLU(slope))


class ContextAwareFuser(Fuser):
    name = "context_aware"
    summary = "Pix2Vox: per-view voxel scores from each view's volume features, softmax over views, weighted sum"
    Params = ContextAwareParams
    takes = frozenset({"volumetric"})

    def __init__(self, params: ContextAwareParams, ctx: BuildContext):
        super().__init__()
        widths = [ctx.input.channels] + params.channels
        self.context = nn.ModuleList(_block(cin, cout, params.negative_slope) for cin, cout in zip(widths, widths[1:]))
        self.multiscale = params.multiscale
        self.score = _block(sum(params.channels) if self.multiscale else widths[-1], 1, params.negative_slope)
        self.out_spec = FeatureSpec("volume", 1, ctx.input.size)

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        b, v = features.shape[:2]
        x, levels = features.flatten(0, 1), []
        for block in self.context:
            x = block(x)
            levels.append(x)
        scores = self.score(torch.cat(levels, dim=1) if self.multiscale else x).view(b, v, *features.shape[3:])
        weights = scores.softmax(dim=1)  # [B, V, D, D, D]
        fused = (weights * features[:, :, -1]).sum(dim=1, keepdim=True)
        return FusionOutput(fused, weights)


@hookimpl
def recon_stages():
    return [ContextAwareFuser]
