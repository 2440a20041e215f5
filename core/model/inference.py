"""A trained model made fast for inference, checked against itself.

Folding each batch norm into the convolution before it and laying 2D convolutions out
channels-last are what keep the reference pipeline's decoder and fusion within a few percent of
its encoder on a CPU. The fold relies on registration order (a convolution registered just
before its batch norm feeds it), which holds in ``Sequential`` containers and in torchvision and
timm blocks but need not hold in a plugin; so the optimised copy is compared with the original
on an example batch, and a fold that changes the output is undone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Optional, Sequence

import torch
from torch import nn

_CONVS = (nn.Conv1d, nn.Conv2d, nn.Conv3d)
_NORMS = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d)
# Relative to the largest logit: a fold changes results only by float32 rounding (about 1e-6).
TOLERANCE = 1e-4


def fold_batchnorm(module: nn.Module) -> int:
    """Fold each eval-mode BatchNorm into the convolution registered just before it; the count."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    folded = 0
    for parent in list(module.modules()):
        children = list(parent.named_children())
        for (conv_name, conv), (bn_name, bn) in zip(children, children[1:]):
            if isinstance(conv, _CONVS) and isinstance(bn, _NORMS) and bn.track_running_stats \
                    and bn.num_features == conv.out_channels:
                setattr(parent, conv_name, fuse_conv_bn_eval(conv.eval(), bn.eval()))
                setattr(parent, bn_name, nn.Identity())
                folded += 1
    return folded


def channels_last(module: nn.Module) -> nn.Module:
    """2D and 3D convolution weights in channels-last order: oneDNN's (and cuDNN's) fast layout."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            m.to(memory_format=torch.channels_last)
        elif isinstance(m, nn.Conv3d):
            m.to(memory_format=torch.channels_last_3d)
    return module


@dataclass(frozen=True)
class Optimised:
    model: nn.Module
    folded: int  # batch norms folded (0 where folding was undone)
    max_abs_diff: float  # largest change of a logit on the example batch
    undone: bool  # the fold changed the output, so the model kept its batch norms


def optimise_for_inference(model: nn.Module, images: torch.Tensor, views: Sequence[str],
                           masks: Optional[torch.Tensor] = None, cameras: Optional[torch.Tensor] = None) -> Optimised:
    """An eval-mode copy of a Reconstructor with batch norms folded and channels-last weights.

    ``images`` (``[B, V, 3, H, W]``, with ``masks`` for an encoder that reads silhouettes and
    ``cameras`` for views of no table) is the example the copy is checked on; the original keeps
    its weights (it is put in eval mode).
    """
    views = tuple(views)
    original = model.eval()
    fast = channels_last(copy.deepcopy(original))
    folded = fold_batchnorm(fast)
    if not folded:  # a layout change alone cannot change the output: no example forwards at start-up
        return Optimised(fast, 0, 0.0, False)
    with torch.inference_mode():
        extra = {} if cameras is None else {"cameras": cameras}
        reference = original(images, views, masks=masks, **extra).logits.float()
        diff = float((fast(images, views, masks=masks, **extra).logits.float() - reference).abs().max())
    if diff > TOLERANCE * (1.0 + float(reference.abs().max())):
        return Optimised(channels_last(copy.deepcopy(original)), 0, diff, True)
    return Optimised(fast, folded, diff, False)
