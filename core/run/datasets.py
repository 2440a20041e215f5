"""Which dataset a run reads, made ready by the pipeline's source plugin (``data.source``).

The source decides where its data lives by default (the synthetic source: ``datasets/<hash of the
data section>``, generated when absent), checks that it fits the pipeline, and opens each split.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

from ..config.schema import PipelineSpec
from ..data.sources import DATASETS_DIR, build_source, data_hash

__all__ = ["DATASETS_DIR", "data_hash", "dataset_root", "ensure_dataset", "open_split"]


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
