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


def fold_children(x: torch.Tensor, f: int) -> torch.Tensor:
    """``[B, C, fD, fD, fD]`` to ``[B, C * f^3, D, D, D]``: each voxel's f^3 children as channels, in
    the order :func:`unfold_children` reads them (channel by channel)."""
    b, c, n = x.shape[:3]
    d = n // f
    x = x.reshape(b, c, d, f, d, f, d, f).permute(0, 1, 3, 5, 7, 2, 4, 6)
    return x.reshape(b, c * f**3, d, d, d)


def unfold_children(x: torch.Tensor, f: int) -> torch.Tensor:
    """``[B, f^3, D, D, D]`` (the children of each voxel, as channels) to ``[B, fD, fD, fD]``."""
    b, _, d = x.shape[:3]
    x = x.view(b, f, f, f, d, d, d).permute(0, 4, 1, 5, 2, 6, 3)
    return x.reshape(b, f * d, f * d, f * d)
