"""Layers that plugins share, where PyTorch's defaults are slow for 3D reconstruction."""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import nn

from .functional import is_channels_last_3d


def conv3d(input: torch.Tensor, weight: torch.Tensor, bias, padding: tuple[int, int, int],
           stride: tuple[int, int, int] = (1, 1, 1), dilation: tuple[int, int, int] = (1, 1, 1),
           groups: int = 1) -> torch.Tensor:
    """``F.conv3d`` with zero padding, by oneDNN for a single float32 CPU sample.

    PyTorch's CPU dispatcher sends a batch of one with ``C * D * H <= 20480`` (every late layer
    of a 64^3 decoder) to its native kernel, about 10x slower than oneDNN's on those shapes.
    Larger batches already take oneDNN, so training is unchanged; results agree to float32 rounding.
    """
    if (
        input.shape[0] == 1
        and input.device.type == "cpu"
        and input.dtype == torch.float32
        and torch.backends.mkldnn.is_available()
        and not torch.compiler.is_compiling()  # torch.compile cannot trace the oneDNN call
    ):
        return torch.mkldnn_convolution(input, weight, bias, padding, stride, dilation, groups)
    return F.conv3d(input, weight, bias, stride, padding, dilation, groups)


def _one_channel_conv3d(input: torch.Tensor, weight: torch.Tensor, bias) -> torch.Tensor:
    """A 3x3x3 convolution of padding 1 to one output channel (every 3D decoder's last layer).

    oneDNN runs a convolution to a single channel far below its speed for a few channels, so the
    three depth taps are computed as three channels of a 1x3x3 convolution and summed shifted
    along depth: out[d] = tap0[d-1] + tap1[d] + tap2[d+1]. A one-off timing on this project's
    CPU (one thread beside two trainings, batch 1 to 8, 32^3 and 64^3, 4 input channels) gave
    1.7-3x faster forward and 1.2-4x with the backward; ``bench/decoder_kernels.py`` times it in
    the paper's decoder.
    """
    taps = conv3d(input, weight[0].transpose(0, 1)[:, :, None], None, (0, 1, 1))  # [B, 3, D, H, W]
    out = taps[:, 1] + F.pad(taps[:, 0, :-1], (0, 0, 0, 0, 1, 0)) + F.pad(taps[:, 2, 1:], (0, 0, 0, 0, 0, 1))
    return (out if bias is None else out + bias)[:, None]


def _bfloat16_backward_fails(conv: nn.Conv3d, input: torch.Tensor) -> bool:
    """Whether oneDNN's bfloat16 weight gradient would come out wrong: on the CPU, stride 1 in depth
    and an input deeper than 1 but shallower than the kernel. It reads memory it never wrote there
    (torch 2.14.1: NaN in one or two tries in ten of a training step of a 3D U-Net whose deepest
    level is 2 x 2 x 2, and in every try once freed memory holds NaN); float32 is right."""
    return (
        input.device.type == "cpu"
        and conv.stride[0] == 1
        and 1 < input.shape[2] < conv.kernel_size[0]
        and torch.is_grad_enabled()
        and torch.is_autocast_enabled("cpu")
        and torch.get_autocast_dtype("cpu") == torch.bfloat16
    )


class Conv3d(nn.Conv3d):
    """``nn.Conv3d`` with faster CPU kernels for what 3D decoders do: a single sample
    (:func:`conv3d`) and a last layer to one channel (:func:`_one_channel_conv3d`); in float32
    where the CPU's bfloat16 backward is wrong (:func:`_bfloat16_backward_fails`: such layers are
    a few voxels deep, so it costs nothing measurable)."""

    def _conv_forward(self, input: torch.Tensor, weight: torch.Tensor, bias):
        if _bfloat16_backward_fails(self, input):
            with torch.autocast("cpu", enabled=False):
                return self._conv_forward(input.float(), weight, bias)
        if self.padding_mode != "zeros" or not isinstance(self.padding, tuple):
            return super()._conv_forward(input, weight, bias)
        if self.out_channels == 1 and _is_same_3x3x3(self):
            return _one_channel_conv3d(input, weight, bias)
        return conv3d(input, weight, bias, self.padding, self.stride, self.dilation, self.groups)


# Per axis, a 3-tap kernel over a nearest x2 upsampling is two 2-tap kernels over the input:
# output 2i reads inputs (i-1, i) with taps (k0, k1 + k2), output 2i+1 reads (i, i+1) with (k0 + k1, k2).
_PHASE_TAPS = ((1.0, 0.0, 0.0), (0.0, 1.0, 1.0)), ((1.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # [phase, tap, k]


@functools.cache
def _phase_taps(device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    # Made once per device: a copy to a GPU on every call would be a host-to-device transfer.
    return torch.tensor(_PHASE_TAPS, device=device, dtype=dtype)


def _is_nearest_x2(module: nn.Module) -> bool:
    if not isinstance(module, nn.Upsample) or module.mode != "nearest" or module.size is not None:
        return False
    scales = module.scale_factor if isinstance(module.scale_factor, tuple) else (module.scale_factor,) * 3
    return all(float(s) == 2.0 for s in scales)


def _is_same_3x3x3(conv: nn.Module) -> bool:
    return (
        isinstance(conv, nn.Conv3d)
        and conv.kernel_size == (3, 3, 3)
        and conv.stride == (1, 1, 1)
        and conv.padding == (1, 1, 1)
        and conv.dilation == (1, 1, 1)
        and conv.groups == 1
        and conv.padding_mode == "zeros"
    )


def upsampled_conv3d(x: torch.Tensor, conv: nn.Conv3d) -> torch.Tensor:
    """``conv(F.interpolate(x, scale_factor=2, mode="nearest"))`` for a 3x3x3 ``conv`` of padding 1,
    without the upsampled copy: each of the 8 output phases is a 2x2x2 convolution of ``x``,
    all 8 in one convolution of 8x the output channels, then interleaved. Exact up to float
    rounding (the zero padding of the upsampled grid is the zero padding of ``x``), at about 8/27
    of the multiply-adds (8 taps for each of 8 phases on ``(n+1)^3`` points, against 27 taps on
    ``(2n)^3``), and on CPU oneDNN runs the wider convolution faster (``bench/decoder_kernels.py``)."""
    out_channels = conv.out_channels
    taps = _phase_taps(conv.weight.device, conv.weight.dtype)
    weight = torch.einsum("aik,bjl,cmn,oqkln->abcoqijm", taps, taps, taps, conv.weight).flatten(0, 3)
    bias = conv.bias.repeat(8) if conv.bias is not None else None
    phases = conv3d(x, weight, bias, (1, 1, 1)).unflatten(1, (2, 2, 2, out_channels))  # [B, 2, 2, 2, O, d+1, h+1, w+1]
    # Channels-last in, channels-last out, so the layers after it keep oneDNN's layout.
    return _Interleave.apply(phases, is_channels_last_3d(x))


_PHASES = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]


def _windows(phases: torch.Tensor) -> list[torch.Tensor]:
    """Each phase's ``[B, O, d, h, w]`` of ``[B, 2, 2, 2, O, d+1, h+1, w+1]``: phase p of an axis reads index i + p."""
    d, h, w = (side - 1 for side in phases.shape[-3:])
    return [phases[:, a, b, c, :, a : a + d, b : b + h, c : c + w] for a, b, c in _PHASES]


def _slots(fine: torch.Tensor, last: bool) -> list[torch.Tensor]:
    """Each phase's ``[B, O, d, h, w]`` view of a grid ``[B, O, 2d, 2h, 2w]`` laid out as ``last`` says."""
    b, o, d, h, w = fine.shape[0], fine.shape[1], *(side // 2 for side in fine.shape[2:])
    if last:
        split = fine.permute(0, 2, 3, 4, 1).view(b, d, 2, h, 2, w, 2, o)
        return [split[:, :, a, :, p, :, c].permute(0, 4, 1, 2, 3) for a, p, c in _PHASES]
    split = fine.view(b, o, d, 2, h, 2, w, 2)
    return [split[:, :, :, a, :, p, :, c] for a, p, c in _PHASES]


class _Interleave(torch.autograd.Function):
    """The 8 phases ``[B, 2, 2, 2, O, d+1, h+1, w+1]`` to the grid ``[B, O, 2d, 2h, 2w]``, with its own
    backward: autograd's for eight slice copies fills and sums eight phase-sized gradients (in a
    torch.profiler run of the CPU pipeline's training step, the fills alone took about as long as
    the convolution's backward); this fills one."""

    @staticmethod
    def forward(ctx, phases: torch.Tensor, last: bool) -> torch.Tensor:
        ctx.last, ctx.shape, ctx.stride = last, phases.shape, phases.stride()
        b, o = phases.shape[0], phases.shape[4]
        d, h, w = (2 * (side - 1) for side in phases.shape[-3:])
        fine = torch.empty(
            b,
            o,
            d,
            h,
            w,
            dtype=phases.dtype,
            device=phases.device,
            memory_format=torch.channels_last_3d if last else torch.contiguous_format,
        )
        for slot, window in zip(_slots(fine, last), _windows(phases)):
            slot.copy_(window)
        return fine

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        grad = grad.contiguous(memory_format=torch.channels_last_3d if ctx.last else torch.contiguous_format)
        # In the convolution's own layout, so its backward takes the gradient without a copy.
        grad_phases = grad.new_empty_strided(ctx.shape, ctx.stride).zero_()
        for window, slot in zip(_windows(grad_phases), _slots(grad, ctx.last)):
            window.copy_(slot)
        return grad_phases, None


class UpsamplingSequential(nn.Sequential):
    """``nn.Sequential`` that runs a nearest x2 ``nn.Upsample`` followed by a same-size 3x3x3
    convolution as one :func:`upsampled_conv3d`. The modules (and so the checkpoints, the batch
    norm folding and the parameters) are those of a plain ``Sequential``; only the arithmetic
    changes, by float rounding."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        modules = list(self)
        i = 0
        while i < len(modules):
            if i + 1 < len(modules) and _is_nearest_x2(modules[i]) and _is_same_3x3x3(modules[i + 1]):
                x, i = upsampled_conv3d(x, modules[i + 1]), i + 2
            else:
                x, i = modules[i](x), i + 1
        return x
