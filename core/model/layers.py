"""Layers that plugins share, where PyTorch's defaults are slow for 3D reconstruction."""

from __future__ import annotations

import torch
from torch import nn


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` that takes oneDNN's kernel for single-sample CPU batches.

    PyTorch's CPU dispatcher sends a batch of one with ``C * D * H <= 20480`` (every late layer
    of a 64^3 decoder) to its native kernel, about 10x slower than oneDNN's on those shapes.
    Larger batches already take oneDNN, so training is unchanged; results agree to float32 rounding.
    """

    def _conv_forward(self, input: torch.Tensor, weight: torch.Tensor, bias):
        if (
            input.shape[0] == 1
            and input.device.type == "cpu"
            and input.dtype == torch.float32
            and self.padding_mode == "zeros"
            and isinstance(self.padding, tuple)
            and torch.backends.mkldnn.is_available()
            and not torch.compiler.is_compiling()  # torch.compile cannot trace the oneDNN call
        ):
            return torch.mkldnn_convolution(input, weight, bias, self.padding, self.stride, self.dilation, self.groups)
        return super()._conv_forward(input, weight, bias)
