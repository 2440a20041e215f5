"""Which dataset a run reads, made ready by the pipeline's source plugin (``data.source``).

The source decides where its data lives by default (the synthetic source: ``datasets/<hash of the
data section>``, generated when absent), checks that it fits the pipeline, and opens each split.
A folder of meshes becomes a test split the pipeline reads (:func:`mesh_test_set`).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Optional

from ..config.data import RigSpec, SplitSpec
from ..config.schema import PipelineSpec
from ..contracts.geometry import without_camera
from ..contracts.nodes import StageSpec
from ..data.sources import DATASETS_DIR, build_source, data_hash

__all__ = ["DATASETS_DIR", "data_hash", "dataset_root", "ensure_dataset", "mesh_test_set", "open_split"]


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


def mesh_test_set(spec: PipelineSpec, meshes: str | os.PathLike, root: Optional[str | os.PathLike] = None,
                  progress: bool = True) -> tuple[PipelineSpec, Path]:
    """The meshes under ``meshes`` as the test split of a dataset in recon's layout, made as the
    pipeline's data section says (its rig and views, resolution, image size, pose, points; views of
    a dataset's own, R2N2's, through the r2n2 rig), and the pipeline reading it (the folder source).

    ``root`` (default: ``datasets/meshes-<hash of the folder's path and those settings>``, remade where
    the meshes changed) must otherwise be new, empty or recon's own dataset of the same settings."""
    from ..data.mesh_dataset import generate_mesh_dataset

    data = spec.data
    rig = RigSpec(type="r2n2") if data.rig.type == "orthographic5" and without_camera(data.views) else data.rig
    rendered = data.model_copy(update={"rig": rig, "split": SplitSpec(train=0, val=0, test=1)})
    if root is None:
        key = f"{Path(meshes).resolve()}\n{data_hash(rendered)}".encode()
        root = DATASETS_DIR / f"meshes-{hashlib.sha256(key).hexdigest()[:12]}"
        # The folder is named by the meshes' folder, not by its contents: meshes changed since are remade there.
        overwrite = True
    else:
        overwrite = False
    root = generate_mesh_dataset(root, meshes, rendered, progress=progress, overwrite=overwrite)
    source = StageSpec(type="folder", params={"root": str(root)})
    return spec.model_copy(update={"data": rendered.model_copy(update={"source": source})}), root
