"""DDP training: two CPU processes with gloo give a single process's weights, and its checkpoints
load in one process. CUDA-only paths are marked ``cuda`` and skip without a GPU."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from recon.core import load_pipeline
from recon.core.run.checkpoint import load_model, read_checkpoint
from recon.core.run.loader import EpochOrder

# No batch norm, no dropout and no random augmentation anywhere (each process draws its own), so
# per-process batches of b are exactly the math of one batch of 2b: 16 train samples, 32 px views,
# 16^3 grids, two accumulation windows of two batches.
TINY_LIFT = [
    "data.samples=32", "data.resolution=16", "data.image_size=32", "data.points=64", "data.num_workers=0",
    "data.augment={}",
    "data.split={train: 0.5, val: 0.25, test: 0.25}",
    "model.encoder.params={channels: [4, 8], stride: 2, out_channels: 4, batch_norm: false}",
    "model.fuser.params={resolution: 8, fusion: [mean, max], channels: null}",
    "model.decoder.params={resolution: 16, channels: [4, 8], upsample: shuffle, batch_norm: false}",
    "train.epochs=1", "train.accumulation_steps=2", "train.lr=0.001", "train.device=cpu", "train.amp=false",
    "eval.batch_size=4",
]
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def _sets(*extra: str) -> list[str]:
    return [a for s in TINY_LIFT + list(extra) for a in ("--set", s)]


@pytest.fixture(scope="module")
def lift_data(tmp_path_factory):
    from recon.core.run.datasets import ensure_dataset

    root = tmp_path_factory.mktemp("lift-data")
    return ensure_dataset(load_pipeline("recon_lift_cpu", TINY_LIFT), root, progress=False)


def _recon(*argv: str, timeout: int = 240) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "recon.core.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def runs(lift_data, tmp_path_factory):
    """The same epoch twice: one process with batch 4, and two gloo processes with batch 2 each."""
    out = tmp_path_factory.mktemp("runs")
    single = _recon("train", "recon_lift_cpu", "--data", str(lift_data), "--out", str(out / "single"), "--quiet",
                    *_sets("train.batch_size=4"))
    assert single.returncode == 0, single.stderr
    ddp = _recon("train", "recon_lift_cpu", "--nproc", "2", "--data", str(lift_data), "--out", str(out / "ddp"),
                 *_sets("train.batch_size=2"))
    assert ddp.returncode == 0, ddp.stderr
    return out / "single", out / "ddp", ddp.stderr


def test_two_processes_give_the_weights_of_one_with_twice_the_batch(runs):
    single, ddp, _ = runs
    a, b = (read_checkpoint(r / "checkpoints" / "last.pt")["model"] for r in (single, ddp))
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(b[name], a[name], rtol=1e-5, atol=1e-6, msg=name)
    (ma,), (mb,) = (
        [json.loads(line) for line in (r / "metrics.jsonl").read_text().splitlines()] for r in (single, ddp)
    )
    assert mb["loss"] == pytest.approx(ma["loss"], rel=1e-5)  # all-reduced: the mean over both processes' samples
    assert mb["val_iou"] == pytest.approx(ma["val_iou"], abs=1e-4)  # sharded val, summed back together


def test_only_rank_0_writes_and_the_checkpoint_loads_in_one_process(runs, lift_data):
    _, ddp, stderr = runs
    assert stderr.count("training 'recon_lift_cpu' on 2 processes (cpu)") == 1
    assert len((ddp / "metrics.jsonl").read_text().splitlines()) == 1
    state = read_checkpoint(ddp / "checkpoints" / "last.pt")
    assert state["world_size"] == 2 and len(state["rank_rng"]) == 2
    assert not any(k.startswith("module.") for k in state["model"])
    spec, model, _ = load_model(ddp / "checkpoints" / "best.pt")
    images = torch.zeros(1, len(spec.data.views), 3, 32, 32)
    assert model(images, tuple(spec.data.views)).logits.shape == (1, 16, 16, 16)


def test_the_processes_share_one_epoch_order():
    whole = EpochOrder(17, seed=3, epoch=2).order
    start = 8  # global samples already done: two steps of 2 processes x batch 2
    parts = [EpochOrder(17, seed=3, epoch=2, start=start, rank=r, world=2).order for r in range(2)]
    for k in range(2):  # step k of both processes together is the single process's batch of 4
        assert sorted(parts[0][2 * k : 2 * k + 2] + parts[1][2 * k : 2 * k + 2]) == sorted(
            whole[start + 4 * k : start + 4 * k + 4]
        )


def test_nproc_refuses_nonsense(capsys):
    from recon.core.cli import main

    assert main(["train", "recon_lift_cpu", "--nproc", "0"]) == 2
    assert "--nproc must be 1 or more" in capsys.readouterr().err


@pytest.mark.cuda
@needs_cuda
def test_float16_autocast_scales_the_gradients():
    from recon.core.run.device import autocast, grad_scaler

    spec = load_pipeline("recon_lift_cpu", TINY_LIFT + ["train.device=cuda", "train.amp=true"]).train
    device = torch.device("cuda")
    scaler = grad_scaler(spec, device)
    assert scaler.is_enabled()
    layer = torch.nn.Linear(8, 1).to(device)
    with autocast(spec, device):
        out = layer(torch.randn(4, 8, device=device))
    assert out.dtype == torch.float16
    scaler.scale(out.float().mean()).backward()
    unscaled = layer.weight.grad.clone() / scaler.get_scale()
    assert scaler.get_scale() > 1 and layer.weight.grad.abs().max() > unscaled.abs().max()


@pytest.mark.cuda
@needs_cuda
def test_the_training_loader_pins_memory_on_cuda(lift_data):
    from recon.core.run.datasets import open_split
    from recon.core.run.loader import make_loader

    spec = load_pipeline("recon_lift_cpu", TINY_LIFT)
    loader = make_loader(open_split(spec, lift_data, "train"), 2, 0, shuffle=True, pin_memory=True)
    assert next(iter(loader))["images"].is_pinned()


@pytest.mark.cuda
@pytest.mark.skipif(torch.cuda.device_count() < 2, reason="needs two CUDA GPUs")
def test_nccl_ddp_on_two_gpus(lift_data, tmp_path):
    r = _recon(
        "run",
        "recon_lift_cpu",
        "--nproc",
        "2",
        "--data",
        str(lift_data),
        "--out",
        str(tmp_path / "run"),
        *_sets("train.batch_size=2", "train.device=cuda", "train.amp=true"),
    )
    assert r.returncode == 0, r.stderr
    assert "2 processes (cuda)" in r.stderr and (tmp_path / "run" / "report.json").is_file()
