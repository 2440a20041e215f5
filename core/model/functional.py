"""Small tensor functions that several plugins share (a plugin never imports another plugin)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def soft_overlap(logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample soft intersection, predicted mass and target mass, in float32.

    Float32 even under autocast: sums over 64^3 voxels lose too much in float16/bfloat16.
    """
    p = torch.sigmoid(logits.float()).flatten(1)
    g = target.float().flatten(1)
    return (p * g).sum(1), p.sum(1), g.sum(1)


def unfold_children(x: torch.Tensor, f: int) -> torch.Tensor:
    """``[B, f^3, D, D, D]`` (the children of each voxel, as channels) to ``[B, fD, fD, fD]``."""
    b, _, d = x.shape[:3]
    x = x.view(b, f, f, f, d, d, d).permute(0, 4, 1, 5, 2, 6, 3)
    return x.reshape(b, f * d, f * d, f * d)


def is_channels_last_3d(x: torch.Tensor) -> bool:
    """Laid out channels-last (fast_layout's convolutions give that) and not also contiguous."""
    return x.dim() == 5 and x.is_contiguous(memory_format=torch.channels_last_3d) and not x.is_contiguous()


def upsampled(x: torch.Tensor) -> torch.Tensor:
    """Trilinear x2 upsampling (``F.interpolate``), whose backward reads its gradient in ``x``'s layout.

    Concatenated to a skip, the result's gradient is a channel slice of the concatenation's, and
    PyTorch's CPU trilinear backward on a slice of a channels-last gradient is slow: upsampling
    [4, 16, 16^3] and concatenating it to [4, 8, 32^3], forward and backward, took 14.8 against 6.9
    ms with the gradient made contiguous first (bfloat16, two threads, one-off timing).
    """
    return _GradientInLayout.apply(F.interpolate(x, scale_factor=2, mode="trilinear"))


class _GradientInLayout(torch.autograd.Function):
    """The identity, whose backward hands on its gradient as a contiguous tensor of the input's layout."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.layout = torch.channels_last_3d if is_channels_last_3d(x) else torch.contiguous_format
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad.contiguous(memory_format=ctx.layout)
