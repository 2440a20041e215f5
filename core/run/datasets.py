"""Which dataset a run reads, made ready by the pipeline's source plugin (``data.source``).

The source decides where its data lives by default (the synthetic source: ``datasets/<hash of the
data section>``, generated when absent), checks that it fits the pipeline, and opens each split.
A folder of meshes becomes a test split the pipeline reads (:func:`mesh_test_set`), and so does each of the
fixed held-out sets of docs/generalisation.md (:func:`heldout_test_set`).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Optional

from ..config.data import HELDOUT_SETS, DataSpec, RigSpec
from ..config.schema import PipelineSpec
from ..contracts.geometry import without_camera
from ..contracts.nodes import StageSpec
from ..data.sources import DATASETS_DIR, build_source, data_hash

__all__ = ["DATASETS_DIR", "data_hash", "dataset_root", "ensure_dataset", "heldout_test_set", "mesh_test_set",
           "open_split"]


def dataset_root(spec: PipelineSpec, data: Optional[str | os.PathLike] = None) -> Path:
    """``data`` (``--data``) if given, else where the pipeline's source keeps its data (``data.root``
    for the synthetic source)."""
    return Path(data) if data is not None else build_source(spec.data).default_root()


def open_split(spec: PipelineSpec, root: Path, split: str, augment: bool = False, load_points: bool = False):
    """One split of the dataset, in the pipeline's views and image size."""
    return build_source(spec.data).open(Path(root), split, augment=augment, load_points=load_points)


def ensure_dataset(spec: PipelineSpec, root: Path, progress: bool = True) -> Path:
    """The dataset at ``root``, made ready by the pipeline's source (the synthetic one generates it)."""
    return build_source(spec.data).prepare(Path(root), progress=progress)


def _as_test_set(data: DataSpec, **content) -> DataSpec:
    """The pipeline's data section as a test set to render (its rig and views, resolution, image size, pose,
    points; views of a dataset's own, R2N2's, through the r2n2 rig), every sample in the test split, with
    ``content`` (kinds, appearance, seed, samples) put in."""
    rig = RigSpec(type="r2n2") if data.rig.type == "orthographic5" and without_camera(data.views) else data.rig
    dumped = data.model_dump()
    dumped.update(rig=rig.model_dump(), split={"train": 0, "val": 0, "test": 1}, **content)
    return DataSpec.model_validate(dumped)


def _reading(spec: PipelineSpec, rendered: DataSpec, root: Path) -> tuple[PipelineSpec, Path]:
    """The pipeline reading the test set ``rendered`` made at ``root`` (the folder source)."""
    source = StageSpec(type="folder", params={"root": str(root)})
    return spec.model_copy(update={"data": rendered.model_copy(update={"source": source})}), root


def mesh_test_set(spec: PipelineSpec, meshes: str | os.PathLike, root: Optional[str | os.PathLike] = None,
                  progress: bool = True) -> tuple[PipelineSpec, Path]:
    """The meshes under ``meshes`` as the test split of a dataset in recon's layout, made as the
    pipeline's data section says (:func:`_as_test_set`), and the pipeline reading it (the folder source).

    ``root`` (default: ``datasets/meshes-<hash of the folder's path and those settings>``, remade where
    the meshes changed) must otherwise be new, empty or recon's own dataset of the same settings."""
    from ..data.mesh_dataset import generate_mesh_dataset

    rendered = _as_test_set(spec.data)
    if root is None:
        key = f"{Path(meshes).resolve()}\n{data_hash(rendered)}".encode()
        root = DATASETS_DIR / f"meshes-{hashlib.sha256(key).hexdigest()[:12]}"
        # The folder is named by the meshes' folder, not by its contents: meshes changed since are remade there.
        overwrite = True
    else:
        overwrite = False
    root = generate_mesh_dataset(root, meshes, rendered, progress=progress, overwrite=overwrite)
    return _reading(spec, rendered, Path(root))


def heldout_test_set(spec: PipelineSpec, name: str, root: Optional[str | os.PathLike] = None,
                     progress: bool = True) -> tuple[PipelineSpec, Path]:
    """The held-out set ``name`` (``HELDOUT_SETS``: its kinds, appearance, seed and size) as the test split
    of a synthetic dataset made as the pipeline's data section says (:func:`_as_test_set`), and the pipeline
    reading it. ``root`` (default: ``datasets/<name>-<hash of its settings>``) must otherwise be new, empty or
    recon's own dataset of the same settings (then it is reused as it is)."""
    from ..data.generator import generate_dataset

    held = HELDOUT_SETS[name]
    rendered = _as_test_set(spec.data, kinds=list(held.kinds), appearance=held.appearance, seed=held.seed,
                            samples=held.samples)
    root = Path(root) if root is not None else DATASETS_DIR / f"{name}-{data_hash(rendered)}"
    return _reading(spec, rendered, generate_dataset(root, rendered, progress=progress))
