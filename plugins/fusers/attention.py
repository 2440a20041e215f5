"""Attention over views: the paper's fixed-view MLP, and a per-view scorer that serves any views."""

from __future__ import annotations

import torch
from pydantic import Field
from torch import nn

from recon.core import BuildContext, FeatureSpec, Fuser, FusionOutput, Params, hookimpl


class AttentionParams(Params):
    hidden: int = Field(512, ge=1)
    dropout: float = Field(0.5, ge=0, lt=1)


class AttentionFuser(Fuser):
    """The paper's fusion: an MLP ``F -> hidden -> V`` (ReLU, dropout, softmax over views).

    Its input is the mean of the ``V`` view vectors (a context for the whole set of views); its
    output is one weight per view *position*, so it serves exactly the views, in the order, it was
    built for. The fused vector is the weighted sum of the view vectors.
    """

    name = "attention"
    summary = "the paper's MLP F->512->V with softmax over views (fixed views and order)"
    Params = AttentionParams
    takes = frozenset({"pooled"})
    any_views = False

    def __init__(self, params: AttentionParams, ctx: BuildContext):
        super().__init__()
        f = ctx.input.channels
        self.views = ctx.views
        self.mlp = nn.Sequential(
            nn.Linear(f, params.hidden), nn.ReLU(inplace=True), nn.Dropout(params.dropout),
            nn.Linear(params.hidden, len(ctx.views)),
        )
        self.out_spec = FeatureSpec("vector", f)

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        weights = self.mlp(features.mean(dim=1)).softmax(dim=1)
        return FusionOutput((features * weights.unsqueeze(-1)).sum(dim=1), weights)


class ViewAttentionFuser(Fuser):
    """Scores each view vector on its own (``F -> hidden -> 1``), softmax over however many views."""

    name = "view_attention"
    summary = "per-view attention scores F->512->1, softmax over any number of views"
    Params = AttentionParams
    takes = frozenset({"pooled"})

    def __init__(self, params: AttentionParams, ctx: BuildContext):
        super().__init__()
        f = ctx.input.channels
        self.score = nn.Sequential(
            nn.Linear(f, params.hidden), nn.ReLU(inplace=True), nn.Dropout(params.dropout), nn.Linear(params.hidden, 1)
        )
        self.out_spec = FeatureSpec("vector", f)

    def forward(self, features: torch.Tensor, views: tuple[str, ...]) -> FusionOutput:
        weights = self.score(features).squeeze(-1).softmax(dim=1)
        return FusionOutput((features * weights.unsqueeze(-1)).sum(dim=1), weights)


@hookimpl
def recon_stages():
    return [AttentionFuser, ViewAttentionFuser]
