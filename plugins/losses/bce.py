"""Binary cross-entropy on the logits."""

from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from pydantic import Field

from recon.core import BuildContext, Loss, Params, hookimpl


class BCEParams(Params):
    pos_weight: Optional[float] = Field(None, gt=0, description="weight of occupied voxels (None: 1)")


class BCELoss(Loss):
    name = "bce"
    summary = "binary cross-entropy with logits, mean over voxels"
    Params = BCEParams

    def __init__(self, params: BCEParams, ctx: BuildContext):
        super().__init__()
        self.pos_weight = params.pos_weight

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pw = None if self.pos_weight is None else logits.new_tensor(self.pos_weight, dtype=torch.float32)
        return F.binary_cross_entropy_with_logits(logits.float(), target.float(), pos_weight=pw)


@hookimpl
def recon_stages():
    return [BCELoss]
