"""The data wing: the synthetic generator and the dataset of the user's meshes, the on-disk layout, loading,
augmentation and checks. Internal: plugins and users reach its public names through :mod:`recon.core`.

Names load on first use, so the generator's worker processes import only what they run.
"""

from importlib import import_module

_LAZY = {
    "generate_dataset": "recon.core.data.generator",
    "generate_sample": "recon.core.data.generator",
    "generate_mesh_dataset": "recon.core.data.mesh_dataset",
    "check_dataset": "recon.core.data.check",
    "Problem": "recon.core.data.check",
    "MultiViewDataset": "recon.core.data.dataset",
    "collate_views": "recon.core.data.dataset",
    "Augmenter": "recon.core.data.augment",
}

__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
