"""Which dataset a run reads, generating it when absent, and refusing one that does not fit.

The default folder is ``datasets/<hash of the data section>``: two pipelines with the same data
settings share one generated dataset, and a change of any setting that alters the samples gives
a new folder instead of silently reusing the old one.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Optional

from ..config.schema import PipelineSpec
from ..data import layout
from ..data.spec import DataSpec
from ..errors import DataError

DATASETS_DIR = Path("datasets")

# Fields that say where, how fast or how augmented the data is read, not what it holds.
_NOT_CONTENT = {"root", "num_workers", "augment"}


def data_hash(data: DataSpec) -> str:
    content = {k: v for k, v in data.model_dump(mode="json").items() if k not in _NOT_CONTENT}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]


def dataset_root(spec: PipelineSpec, data: Optional[str | os.PathLike] = None) -> Path:
    """``data`` if given, else the pipeline's ``data.root``, else ``datasets/<hash>``."""
    if data is not None:
        return Path(data)
    if spec.data.root is not None:
        return Path(spec.data.root)
    return DATASETS_DIR / data_hash(spec.data)


def open_split(spec: PipelineSpec, root: Path, split: str, augment: bool = False, load_points: bool = False):
    """One split of the dataset, in the pipeline's views and image size."""
    from ..data.dataset import MultiViewDataset

    data = spec.data
    return MultiViewDataset(root, split, views=data.views, augment=data.augment if augment else None,
                            image_size=data.image_size, load_points=load_points)


def ensure_dataset(spec: PipelineSpec, root: Path, progress: bool = True) -> Path:
    """The dataset at ``root``, generated at the pipeline's data settings when it has no manifest."""
    if not (root / layout.MANIFEST).is_file():
        from ..data.generator import generate_dataset

        generate_dataset(root, spec.data, progress=progress)
    check_dataset(spec, root)
    return root


def check_dataset(spec: PipelineSpec, root: Path) -> dict:
    """The manifest of ``root``, refused when its grids or views do not fit ``spec``.

    Images of another size are fine: the dataset resizes them to ``data.image_size``.
    """
    manifest = layout.read_manifest(root)
    want = spec.data
    problems = []
    if manifest.get("resolution") != want.resolution:
        problems.append(f"its grids are {manifest.get('resolution')}^3, the pipeline's data.resolution is {want.resolution}")
    missing = [v for v in want.views if v not in manifest.get("views", want.views)]
    if missing:
        problems.append(f"it has no {', '.join(missing)} view(s) (it has {', '.join(manifest['views'])})")
    if problems:
        raise DataError(
            f"dataset {root} does not match the pipeline '{spec.name}': " + "; ".join(problems)
            + ". Point --data at a dataset made with these settings, or leave --data out to generate one"
        )
    return manifest
