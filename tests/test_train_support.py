"""Shared by the training, evaluation, report and compare tests: a tiny dataset and a tiny run.

Both live under pytest's session base folder and are made only when absent there, so modules
that import these fixtures share them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from recon.core import load_pipeline

# 24 samples (12 train, 6 val, 6 test), 32 px views, 16^3 grids, timm's test_resnet: seconds per epoch.
TINY = [
    "data.samples=24", "data.resolution=16", "data.image_size=32", "data.points=64", "data.num_workers=0",
    "data.split={train: 0.5, val: 0.25, test: 0.25}",
    "model.encoder.type=timm", "model.encoder.params={model: test_resnet, weights: none}",
    "model.fuser.params.hidden=32",
    "model.decoder.params={resolution: 16, hidden: 64, base: 8, channels: [8, 4]}",
    "train.epochs=2", "train.batch_size=4", "train.accumulation_steps=2", "train.lr=0.001", "train.device=cpu",
    "eval.batch_size=4", "eval.report_samples=2",
]


def tiny_spec(*extra: str):
    return load_pipeline("enhanced_pix2vox_cpu", TINY + list(extra))


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    from recon.core.run.datasets import ensure_dataset

    root = tmp_path_factory.getbasetemp() / "recon-tiny-data"
    return ensure_dataset(tiny_spec(), root, progress=False)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, tiny_data) -> Path:
    """A finished two-epoch run folder (not evaluated)."""
    from recon.core.engine.train import start

    root = tmp_path_factory.getbasetemp() / "recon-tiny-run"
    if not (root / "checkpoints" / "best.pt").is_file():
        start(tiny_spec(), tiny_data, root, quiet=True).fit()
    return root
