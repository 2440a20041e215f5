"""Parameter-free fusion: the mean or the element-wise maximum over views, of vectors or volumes."""

from __future__ import annotations

import torch

from recon.core import BuildContext, FeatureSpec, Fuser, FusionOutput, Params, hookimpl

_FUSED = {"pooled": "vector", "volumetric": "volume"}


class _Pooling(Fuser):
    takes = frozenset(_FUSED)

    def __init__(self, params: Params, ctx: BuildContext):
        super().__init__()
        self.out_spec = FeatureSpec(_FUSED[ctx.input.kind], ctx.input.channels, ctx.input.size)


class MeanFuser(_Pooling):
    name = "mean"
    summary = "mean over views (vectors or volumes); equal weights"

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        b, v = features.shape[:2]
        return FusionOutput(features.mean(dim=1), features.new_full((b, v), 1.0 / v))


class MaxFuser(_Pooling):
    name = "max"
    summary = "element-wise maximum over views; weight = share of elements each view wins"

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        fused, winner = features.max(dim=1)
        v = features.shape[1]
        share = torch.nn.functional.one_hot(winner.flatten(1), v).float().mean(dim=1)
        return FusionOutput(fused, share)


@hookimpl
def recon_stages():
    return [MeanFuser, MaxFuser]
