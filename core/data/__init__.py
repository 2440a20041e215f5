"""Multi-view datasets: the synthetic generator, the on-disk layout, loading and augmentation.

The torch-side names (``MultiViewDataset``, ``collate_views``, ...) load on first use, so the
generator's worker processes start without importing torch.
"""

from importlib import import_module

from recon.core.data.spec import SHAPE_KINDS, AugmentSpec, DataSpec

_LAZY = {
    "generate_dataset": ".generator",
    "generate_sample": ".generator",
    "check_dataset": ".check",
    "Problem": ".check",
    "show_sample": ".show",
    "MultiViewDataset": ".dataset",
    "collate_views": ".dataset",
    "normalize": ".dataset",
    "denormalize": ".dataset",
    "IMAGENET_MEAN": ".dataset",
    "IMAGENET_STD": ".dataset",
    "Augmenter": ".augment",
    "bench_loader": ".bench",
}

__all__ = ["SHAPE_KINDS", "AugmentSpec", "DataSpec", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
