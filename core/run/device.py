"""Where a model runs and in what precision: the device, training's autocast and gradient scaler,
and inference's precision (``eval.precision``)."""

from __future__ import annotations

import contextlib
import gc
import os
from dataclasses import dataclass
from typing import Optional, get_args

import torch

from ..config.schema import InferencePrecision, TrainSpec
from ..contracts.errors import PipelineError
from ..model.functional import is_channels_last_3d

ALLOC_CONF = "PYTORCH_CUDA_ALLOC_CONF"


def pick_device(name: str) -> torch.device:
    """``auto`` is CUDA when present, else the CPU; an unavailable CUDA device is a user error."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except RuntimeError as e:
        raise PipelineError(f"train.device: {name!r} is not a device; use auto, cpu, cuda or cuda:N") from e
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise PipelineError(f"train.device is {name!r} but no CUDA GPU is available; use auto or cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise PipelineError(f"train.device is {name!r} but only {torch.cuda.device_count()} GPU(s) are visible")
        # Segments that grow in place keep fragmentation down when batch shapes vary (the val pass).
        # It is read when the allocator starts, so it must be set before the first CUDA tensor.
        os.environ.setdefault(ALLOC_CONF, "expandable_segments:True")
    elif device.type != "cpu":
        raise PipelineError(f"train.device: {name!r} is not supported; use auto, cpu, cuda or cuda:N")
    return device


def _cpu_has(*features: str) -> bool:
    capabilities = torch.cpu.get_capabilities() if hasattr(torch.cpu, "get_capabilities") else {}
    return any(capabilities.get(f) for f in features)


def native_bfloat16() -> bool:
    """Whether this CPU computes bfloat16 itself (oneDNN's AVX512-BF16 or AMX kernels)."""
    return _cpu_has("avx512_bf16", "amx_bf16")


def _native_on_cpu(dtype: torch.dtype) -> bool:
    return native_bfloat16() if dtype == torch.bfloat16 else _cpu_has("avx512_fp16", "amx_fp16")


def amp_dtype(train: TrainSpec, device: torch.device):
    """float16 on CUDA, bfloat16 on the CPU when asked for (``auto``: where the CPU has it
    natively); None means full precision."""
    if not train.amp:
        return None
    if device.type == "cuda":
        return torch.float16
    wanted = native_bfloat16() if train.amp_cpu_bfloat16 == "auto" else train.amp_cpu_bfloat16
    return torch.bfloat16 if wanted else None


@dataclass(frozen=True)
class Precision:
    """What a model computes in on ``device``: float32 (``dtype`` None), or autocast to ``dtype``.

    Autocast runs the convolutions and matrix products in ``dtype`` and keeps its float32 list
    (losses, reductions such as ``binary_cross_entropy_with_logits``) in float32; recon's losses,
    the logits handed to metrics and the averages over turns are cast to float32 besides.
    """

    device: torch.device
    dtype: Optional[torch.dtype] = None
    asked: str = "float32"  # as the setting gave it (auto, or a precision's name)
    why: str = ""  # why ``auto`` chose it, or what to know about the choice

    @property
    def name(self) -> str:
        return "float32" if self.dtype is None else str(self.dtype).removeprefix("torch.")

    def autocast(self):
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def record(self) -> dict:
        """What report.json and bench's JSON keep of the choice."""
        return {"precision": self.name, "asked": self.asked, "device": str(self.device), "why": self.why}

    def describe(self, setting: str = "eval.precision") -> str:
        return f"{self.name} on {self.device} ({setting} {self.asked}" + (f": {self.why})" if self.why else ")")


def training_precision(train: TrainSpec, device: torch.device) -> Precision:
    """Training's precision (``train.amp``, ``train.amp_cpu_bfloat16``): see :func:`amp_dtype`."""
    return Precision(device, amp_dtype(train, device), "train.amp")


INFERENCE_PRECISIONS: tuple[str, ...] = get_args(InferencePrecision)
_DTYPES = {"float32": None, "bfloat16": torch.bfloat16, "float16": torch.float16}


def inference_precision(asked: str, device: torch.device) -> Precision:
    """``eval.precision`` on ``device``. ``auto``: bfloat16 on a CPU that computes it natively (the
    detection training's ``amp_cpu_bfloat16: auto`` reads), float32 on one that does not (emulated
    bfloat16 is slower than float32 there); on CUDA bfloat16 where the GPU has it (float32's range:
    no logit or activation overflows), else float16; float32 elsewhere."""
    if asked not in INFERENCE_PRECISIONS:
        raise PipelineError(f"eval.precision: {asked!r} is not a precision; use {', '.join(INFERENCE_PRECISIONS)}")
    if asked != "auto":
        dtype = _DTYPES[asked]
        emulated = device.type == "cpu" and dtype is not None and not _native_on_cpu(dtype)
        why = f"this CPU has no native {asked}: emulated, slower than float32" if emulated else ""
        return Precision(device, dtype, asked, why)
    if device.type == "cuda":
        # Ampere (compute capability 8) and later, and ROCm's GPUs; earlier ones only emulate it.
        if torch.version.hip or torch.cuda.get_device_capability(device)[0] >= 8:
            return Precision(device, torch.bfloat16, asked, "this GPU computes bfloat16")
        return Precision(device, torch.float16, asked, "this GPU has no bfloat16")
    if device.type == "cpu":
        if native_bfloat16():
            return Precision(device, torch.bfloat16, asked, "this CPU has native bfloat16")
        return Precision(device, None, asked, "this CPU has no native bfloat16")
    return Precision(device, None, asked, f"no reduced precision on {device.type}")


def precision_note(train: TrainSpec, device: torch.device) -> str:
    dtype = amp_dtype(train, device)
    name = {None: "float32", torch.float16: "float16 autocast", torch.bfloat16: "bfloat16 autocast"}[dtype]
    why = ""
    if device.type == "cpu" and train.amp and train.amp_cpu_bfloat16 == "auto":
        why = " (train.amp_cpu_bfloat16 auto: " + (
            "this CPU has native bfloat16)" if dtype else "this CPU has no native bfloat16)"
        )
    return f"training on {device} in {name}{why}"


def autocast(train: TrainSpec, device: torch.device):
    return training_precision(train, device).autocast()


def grad_scaler(train: TrainSpec, device: torch.device) -> torch.amp.GradScaler:
    """A scaler that is active only for float16 (bfloat16 has float32's range and needs none)."""
    return torch.amp.GradScaler(device.type, enabled=amp_dtype(train, device) == torch.float16)


def free_cached_memory(device: torch.device) -> None:
    """Give the allocator's cached blocks back between epochs, so the val pass and other
    processes on the GPU find room."""
    if device.type == "cuda":
        gc.collect()
        torch.cuda.empty_cache()


def fast_layout(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """Conv3d weights in channels-last order on the CPU, and batch norm trained on contiguous copies.

    oneDNN then runs the backward pass too; in the default layout PyTorch falls back to a slow
    kernel for few-channel 32^3 and 64^3 layers (measured: 8.5 s against 0.18 s for one
    8->4-channel 32^3 layer, batch 16), which made the decoder cost more than the ResNet.
    The convolutions' outputs are then channels-last, and BatchNorm3d's CPU forward and backward
    on those took 10.3 against 2.5 ms on contiguous ones for [4, 8, 32, 32, 32] in float32, and
    11.9 against 1.2 in bfloat16 (two threads, one-off timing): so each one in training
    normalises a contiguous copy and hands its output on channels-last again, for the next
    convolution (recon_lift_cpu's training step: 0.93x).
    """
    if device.type == "cpu":
        for module in model.modules():
            if isinstance(module, torch.nn.Conv3d):
                module.to(memory_format=torch.channels_last_3d)
            elif isinstance(module, torch.nn.BatchNorm3d) and not hasattr(module, _CHANNELS_LAST_INPUT):
                module.register_forward_pre_hook(_normalise_contiguous)
                module.register_forward_hook(_hand_on_channels_last)
                setattr(module, _CHANNELS_LAST_INPUT, False)
    return model


_CHANNELS_LAST_INPUT = "_recon_channels_last_input"  # set by the pre-hook for the hook after forward


def _normalise_contiguous(module: torch.nn.Module, args: tuple):
    last = module.training and is_channels_last_3d(args[0])
    setattr(module, _CHANNELS_LAST_INPUT, last)
    return (args[0].contiguous(), *args[1:]) if last else None


def _hand_on_channels_last(module: torch.nn.Module, args: tuple, out: torch.Tensor):
    return out.contiguous(memory_format=torch.channels_last_3d) if getattr(module, _CHANNELS_LAST_INPUT) else None


def make_optimizer(params, name: str, lr: float, weight_decay: float) -> torch.optim.Optimizer:
    """Adam or AdamW, fused: one kernel over all parameters instead of a few per tensor.

    On the CPU that made an optimiser step over the reference pipeline's 59M parameters 10x faster
    (1.37 s against 0.13 s, measured in one process).
    """
    opt = torch.optim.AdamW if name == "adamw" else torch.optim.Adam
    return opt(params, lr=lr, weight_decay=weight_decay, fused=True)
