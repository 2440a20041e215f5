"""How far a model is from what the machine can do: its measured peak and the model's arithmetic.

The peak is measured, not looked up: a square matrix product as large as a short time allows,
by ``torch.mm`` and as a 1x1 convolution (the better of the two is the peak: the most arithmetic a
kernel of this PyTorch build gets from the machine), and a large memory copy, each in the
precision the model is timed in, in the same process as the model's timings.
A model's FLOPs are PyTorch's count (``torch.utils.flop_counter``: convolutions and matrix
products, a multiply-add counting two; the element-wise rest is not counted, and it is what a
matrix unit cannot speed up), so ``achieved`` is the fraction of the product's rate the model
sustains.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import torch

from .timing import wall_seconds

# The product grows from SMALLEST until one takes MATMUL_S or reaches the largest side, so an
# emulated precision (hundreds of times slower) is measured in a second as a native one is.
SMALLEST, MATMUL_S = 256, 0.2
LARGEST = {"cpu": 4096, "cuda": 16384}
# Larger than any last-level cache, so the copy is timed from and to memory.
COPY_MIB = {"cpu": 256, "cuda": 1024}


def flops(fn: Callable[[], Any]) -> float:
    """Floating-point operations of one call (a multiply-add counts two), by PyTorch's counter."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def _product(kernel: str, n: int, dtype: torch.dtype, device: torch.device) -> Callable[[], Any]:
    """An ``n x n`` by ``n x n`` product (``2 n^3`` FLOPs) by ``torch.mm``, or as a 1x1 convolution of
    ``n`` channels over ``n`` pixels, channels-last: the path of a model's convolutions (oneDNN on
    a CPU, cuDNN on CUDA), which on a CPU without native bfloat16 is many times faster than the
    matrix product's own fallback in bfloat16."""
    g = torch.Generator(device=device).manual_seed(0)
    a, b = (torch.randn(n, n, generator=g, device=device).to(dtype) for _ in range(2))
    if kernel == "matmul":
        return lambda: torch.mm(a, b)
    # [1, n channels, n / 32, 32]: n pixels in a shape oneDNN tiles well (a column of n pixels it does not).
    image = a.t().reshape(1, n, n // 32, 32).contiguous(memory_format=torch.channels_last)
    weight = b[:, :, None, None].contiguous(memory_format=torch.channels_last)
    return lambda: torch.nn.functional.conv2d(image, weight)


def product_peak(kernel: str, dtype: Optional[torch.dtype], device: torch.device) -> tuple[float, int]:
    """The best rate (FLOP/s) of :func:`_product` in ``dtype`` (None: float32) over sides that
    double from SMALLEST, and the side that gave it."""
    dtype = dtype or torch.float32
    best, side, n = 0.0, SMALLEST, SMALLEST
    while True:
        seconds = wall_seconds(_product(kernel, n, dtype, device), repeats=3, warmup=1, device=device, reduce=min)
        if 2 * n**3 / seconds > best:
            best, side = 2 * n**3 / seconds, n
        if seconds >= MATMUL_S or n >= LARGEST.get(device.type, LARGEST["cpu"]):
            return best, side
        n *= 2


def copy_peak(dtype: Optional[torch.dtype], device: torch.device) -> dict[str, float]:
    """Bytes read and written per second by a copy of COPY_MIB between two tensors of ``dtype``."""
    dtype = dtype or torch.float32
    size = COPY_MIB.get(device.type, COPY_MIB["cpu"]) * 2**20
    src = torch.ones(size // torch.empty((), dtype=dtype).element_size(), dtype=dtype, device=device)
    dst = torch.empty_like(src)
    seconds = wall_seconds(lambda: dst.copy_(src), repeats=3, warmup=1, device=device, reduce=min)
    return {"copy_gb_s": 2 * size / seconds / 1e9}


def machine_peak(dtype: Optional[torch.dtype], device: torch.device) -> dict[str, float]:
    """The product's rate in ``dtype`` by either kernel (the better is the peak), the copy's, and
    the ridge between them: the FLOPs per byte above which arithmetic, not memory, limits a kernel."""
    peak: dict[str, float] = {}
    for kernel in ("matmul", "conv"):
        rate, side = product_peak(kernel, dtype, device)
        peak.update({f"{kernel}_gflop_s": rate / 1e9, f"{kernel}_side": side})
    peak["peak_gflop_s"] = max(peak["matmul_gflop_s"], peak["conv_gflop_s"])
    peak.update(copy_peak(dtype, device))
    peak["ridge_flop_per_byte"] = peak["peak_gflop_s"] / peak["copy_gb_s"]
    return peak


def achieved(gflop: float, samples: int, seconds: float, peak: dict[str, float]) -> float:
    """The fraction of the peak product rate that ``samples`` of ``gflop`` each in ``seconds`` sustain."""
    return gflop * samples / seconds / peak["peak_gflop_s"]
