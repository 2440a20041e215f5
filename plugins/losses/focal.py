"""Focal loss (Lin et al. 2017) on the logits, as ``torchvision.ops.sigmoid_focal_loss`` defines it."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field

from recon.core import BuildContext, Loss, Params, hookimpl


class FocalParams(Params):
    alpha: float = Field(0.25, ge=-1, le=1, description="weight of the occupied class; negative: none")
    gamma: float = Field(2.0, ge=0)


class FocalLoss(Loss):
    name = "focal"
    summary = "sigmoid focal loss (alpha 0.25, gamma 2), mean over voxels"
    Params = FocalParams

    def __init__(self, params: FocalParams, ctx: BuildContext):
        super().__init__()
        self.alpha, self.gamma = params.alpha, params.gamma

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        x, t = logits.float(), target.float()
        p = torch.sigmoid(x)
        ce = F.binary_cross_entropy_with_logits(x, t, reduction="none")
        p_t = p * t + (1 - p) * (1 - t)
        loss = ce * (1 - p_t) ** self.gamma
        if self.alpha >= 0:
            loss = loss * (self.alpha * t + (1 - self.alpha) * (1 - t))
        return loss.mean()


@hookimpl
def recon_stages():
    return [FocalLoss]
