"""Where a pipeline's dataset source keeps its data, and building that source.

Dataset sources are plugins of the ``dataset`` stage (:class:`recon.core.DatasetSource`); the
built-in ``synthetic`` and ``folder`` sources live in ``recon.plugins.datasets.conventions``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..config.data import DEFAULT_APPEARANCE, DataSpec
from ..contracts.stages import DatasetSource
from ..registry import build_stage

DATASETS_DIR = Path("datasets")

# Fields that say where, how fast, how augmented or by which source the data is read, not what the
# synthetic samples hold. ``source`` is among them so that datasets generated before sources were
# plugins keep their folder name.
_NOT_CONTENT = {"root", "num_workers", "augment", "source", "view_draw", "train_views", "val_views"}


def data_hash(data: DataSpec) -> str:
    """The name of the folder that holds the samples ``data`` describes: a hash of what they hold.

    The default rig (the five views) and appearance (shaded) are left out, so datasets made before rigs and
    appearances existed keep their folder."""
    content = {k: v for k, v in data.model_dump(mode="json").items() if k not in _NOT_CONTENT}
    if data.rig.type == "orthographic5":
        del content["rig"]
    if data.appearance == DEFAULT_APPEARANCE:
        del content["appearance"]
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:12]


def build_source(data: DataSpec) -> DatasetSource:
    """The source plugin of a pipeline's ``data`` section."""
    return build_stage("dataset", data.source, data)
