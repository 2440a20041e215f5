"""How images reach the stages: uint8 RGB ``[..., 3, H, W]`` normalised with ImageNet's mean and std."""

from __future__ import annotations

import torch

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_MEAN = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
_STD = torch.tensor(IMAGENET_STD).view(3, 1, 1)


def normalize(images: torch.Tensor) -> torch.Tensor:
    """uint8 ``[..., 3, H, W]`` to float32 normalised with the ImageNet mean and std."""
    return (images.float() / 255.0 - _MEAN) / _STD


def denormalize(images: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`normalize`, as float in [0, 1] ``[..., 3, H, W]``."""
    return (images * _STD.to(images.device) + _MEAN.to(images.device)).clamp(0.0, 1.0)
