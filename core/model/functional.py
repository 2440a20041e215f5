"""Small tensor functions that several plugins share (a plugin never imports another plugin)."""

from __future__ import annotations

import torch


def soft_overlap(logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample soft intersection, predicted mass and target mass, in float32.

    Float32 even under autocast: sums over 64^3 voxels lose too much in float16/bfloat16.
    """
    p = torch.sigmoid(logits.float()).flatten(1)
    g = target.float().flatten(1)
    return (p * g).sum(1), p.sum(1), g.sum(1)
