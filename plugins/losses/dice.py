"""Soft Dice loss: ``1 - (2 sum(p g) + s) / (sum(p) + sum(g) + s)`` per sample, mean over the batch."""

from __future__ import annotations

import torch
from pydantic import Field

from recon.core import BuildContext, Loss, Params, hookimpl, soft_overlap


class DiceParams(Params):
    smooth: float = Field(1.0, ge=0, description="added to both sides; keeps empty grids defined")


class DiceLoss(Loss):
    name = "dice"
    summary = "soft Dice loss per sample, mean over the batch"
    Params = DiceParams

    def __init__(self, params: DiceParams, ctx: BuildContext):
        super().__init__()
        self.smooth = params.smooth

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        inter, p, g = soft_overlap(logits, target)
        return (1 - (2 * inter + self.smooth) / (p + g + self.smooth)).mean()


@hookimpl
def recon_stages():
    return [DiceLoss]
