"""Wall time and peak memory, measured as bench measures them."""

from __future__ import annotations

import resource
import statistics
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import torch

from ..run.host_memory import release_freed_memory


def wall_seconds(fn: Callable[[], Any], repeats: int, warmup: int = 2, device: torch.device | None = None,
                 reduce: Callable[[list[float]], float] = statistics.median) -> float:
    """Wall time of ``fn`` over ``repeats`` calls after ``warmup``: the median by default; the
    minimum (``reduce=min``) is the figure least disturbed on a shared machine."""
    def once():
        fn()
        if device is not None and device.type == "cuda":  # launches are asynchronous
            torch.cuda.synchronize(device)

    for _ in range(warmup):
        once()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        once()
        times.append(time.perf_counter() - start)
    return reduce(times)


def peak_rss_mib() -> float:
    """The process's peak resident set since it began (or since :func:`peak_memory` reset it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@contextmanager
def peak_memory(device: torch.device) -> Iterator[dict[str, float]]:
    """``{"mib": peak}`` of the block: the allocator's on CUDA, the resident set's on the CPU.

    On the CPU the peak is reset first (``/proc/self/clear_refs``, Linux), so training is not
    billed for inference's peak; where that is refused, the figure is the process's peak so far.
    """
    out: dict[str, float] = {}
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    else:
        release_freed_memory()  # else the resident set starts at what the last phase kept
        try:
            Path("/proc/self/clear_refs").write_text("5")
        except OSError:
            pass
    yield out
    out["mib"] = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else peak_rss_mib()
