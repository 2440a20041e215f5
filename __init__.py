"""recon: a few 2D views of an object to a 3D voxel grid, with deep learning, as plugins.

>>> from recon import ReconstructionPipeline
>>> voxels = ReconstructionPipeline.from_checkpoint("runs/a/checkpoints/best.pt").reconstruct(views)

The names a user reaches for first, from :mod:`recon.core`, which stays the whole public surface
(plugins import from there). This file is the top of the package: the repository's root is
``recon``, its ``core/`` and ``plugins/`` folders ``recon.core`` and ``recon.plugins``
(``package-dir`` in pyproject.toml). Nothing is imported until a name is used, so importing a
plugin (which imports ``recon`` first) stays cheap.
"""

from importlib import import_module

__all__ = [
    "ReconstructionPipeline", "load_pipeline", "load_model", "build_model", "dump_pipeline", "PipelineSpec",
    "ReconError", "PipelineError", "CheckpointError", "DataError", "__version__",
]


def __getattr__(name: str):
    if name in __all__:
        value = getattr(import_module("recon.core"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
