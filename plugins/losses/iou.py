"""Soft IoU (Jaccard) loss: ``1 - (sum(p g) + s) / (sum(p) + sum(g) - sum(p g) + s)`` per sample."""

from __future__ import annotations

import torch
from pydantic import Field

from recon.core import BuildContext, Loss, Params, hookimpl, soft_overlap


class IoUParams(Params):
    smooth: float = Field(1.0, ge=0)


class SoftIoULoss(Loss):
    name = "iou"
    summary = "soft IoU (Jaccard) loss per sample, mean over the batch"
    Params = IoUParams

    def __init__(self, params: IoUParams, ctx: BuildContext):
        super().__init__()
        self.smooth = params.smooth

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        inter, p, g = soft_overlap(logits, target)
        return (1 - (inter + self.smooth) / (p + g - inter + self.smooth)).mean()


@hookimpl
def recon_stages():
    return [SoftIoULoss]
