"""The run folder: what it holds and how big, one numbering of epochs, and a run killed at any point
of a checkpoint save that resumes (to the same weights) or starts again cleanly."""

from __future__ import annotations

import builtins
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from recon.core import load_pipeline
from recon.core.cli import main
from recon.core.engine.train import _optional_tensorboard, resume, start
from recon.core.run import files
from recon.core.run.checkpoint import load_model, read_checkpoint
from recon.core.run.run_folder import RunFolder

from support import tiny_spec

TIMING = {"seconds", "samples_per_s", "time_data", "time_forward", "time_backward", "time_val"}
POINTS = ("before the temporary file", "during the temporary file", "after the temporary file",
          "before the rename", "after the rename")
# The checkpoint saves of the tiny run, in order (its second epoch is no better than its first).
SAVES = ("best.pt, epoch 1", "last.pt, epoch 1", "last.pt, epoch 2", "best.pt, threshold")


def _metrics(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in RunFolder(run).read_metrics()]


def _assert_same_weights(a: Path, b: Path) -> None:
    wa, wb = read_checkpoint(a)["model"], read_checkpoint(b)["model"]
    assert wa.keys() == wb.keys()
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


# What a run folder holds -------------------------------------------------------------------


def test_a_run_folder_holds_what_docs_runs_md_says(tiny_run):
    expected = {"pipeline.yaml", "metrics.jsonl", "metrics.csv", "train.log", "checkpoints/best.pt",
                "checkpoints/last.pt"}
    assert {f for f in _files(tiny_run) if not f.startswith("tensorboard/")} == expected


def test_best_pt_holds_what_inference_needs_and_last_pt_the_training_state(tiny_run):
    best = torch.load(tiny_run / "checkpoints" / "best.pt", map_location="cpu", weights_only=True)
    last = torch.load(tiny_run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    assert {"model", "pipeline", "plugins", "threshold", "threshold_source", "epoch", "data_root"} <= set(best)
    assert not {"optimizer", "scheduler", "scaler", "rng", "sums"} & set(best)
    assert {"optimizer", "scheduler", "scaler", "rng", "sums", "best"} <= set(last)
    # best.pt is the weights and a few KB; last.pt adds Adam's two moments of every weight.
    weights = sum(t.numel() * t.element_size() for t in best["model"].values())
    size_best, size_last = (os.path.getsize(tiny_run / "checkpoints" / n) for n in ("best.pt", "last.pt"))
    assert weights < size_best < weights + 200_000
    assert size_last > 2.5 * weights
    load_model(tiny_run / "checkpoints" / "best.pt")  # what evaluate and reconstruct do with it


def test_epochs_are_numbered_from_1_everywhere(tiny_run):
    records = RunFolder(tiny_run).read_metrics()
    assert [r["epoch"] for r in records] == [1, 2]
    with (tiny_run / "metrics.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in table] == [1, 2]
    for row, record in zip(table, records):  # the same numbers, at full precision
        assert float(row["val_iou"]) == record["val_iou"] and float(row["terms.bce"]) == record["terms"]["bce"]
    last, best = (read_checkpoint(tiny_run / "checkpoints" / n) for n in ("last.pt", "best.pt"))
    assert last["epoch"] == 2 and last["best"]["epoch"] == best["epoch"]
    assert records[best["epoch"] - 1]["val_iou"] == max(r["val_iou"] for r in records)
    log = (tiny_run / "train.log").read_text()
    assert "  epoch 1/2  loss " in log and "  epoch 2/2  loss " in log


def test_train_log_keeps_what_the_terminal_showed(tmp_path, tiny_data, capsys):
    start(tiny_spec("train.epochs=1"), tiny_data, tmp_path / "run").fit()
    shown = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    logged = (tmp_path / "run" / "train.log").read_text().splitlines()
    assert len(shown) == len(logged) >= 3
    for screen, log in zip(shown, logged):
        assert log.endswith("  " + screen) and log[:4].isdigit()  # each line with its date and time


def test_tensorboard_is_an_install_extra_and_its_absence_is_said(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if tensorboard were not installed
    writer, note = _optional_tensorboard(RunFolder(tmp_path))
    assert writer is None
    assert note == ("TensorBoard: not installed, so no event files are written (pip install 'recon[tensorboard]'); "
                    "metrics.jsonl and metrics.csv hold the same numbers")


def test_with_the_extra_tensorboard_has_every_epoch_numbered_from_1(tiny_run):
    pytest.importorskip("tensorboard")  # recon[tensorboard]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tiny_run / "tensorboard"))
    events.Reload()
    records = RunFolder(tiny_run).read_metrics()
    assert [(e.step, e.value) for e in events.Scalars("val/iou")] == [
        (r["epoch"], pytest.approx(r["val_iou"])) for r in records]


# A kill -9 at each point of a checkpoint save ---------------------------------------------


@pytest.fixture(scope="module")
def killed(tiny_data, tmp_path_factory):
    """``{(save, point): folder}``: the run folder as a kill -9 at that point of that checkpoint save
    leaves it. A kill changes nothing on disk, so the folder is copied at each point and the run goes
    on; the copy is what the killed run would have left."""
    base = tmp_path_factory.mktemp("killed")
    run = base / "run"
    saves: list[dict] = []  # one per checkpoint save: its label and its copies
    saving_now = [False]  # inside a checkpoint save, between its open and its rename
    real_open, real_save, real_fsync, real_replace = builtins.open, torch.save, os.fsync, os.replace

    def copy(point: str) -> None:
        saves[-1]["copies"][point] = shutil.copytree(run, base / f"{len(saves):02d}-{len(saves[-1]['copies'])}")

    def opening(path, *args, **kwargs):
        if str(path).endswith(".pt.tmp"):
            saves.append({"copies": {}})
            saving_now[0] = True
            copy("before the temporary file")
        return real_open(path, *args, **kwargs)

    def saving(obj, f, *args, **kwargs):
        if not getattr(f, "name", "").endswith(".pt.tmp"):
            return real_save(obj, f, *args, **kwargs)
        saves[-1]["label"] = f"{Path(f.name).name[1:-4]}, " + (
            "threshold" if obj["threshold_source"] == "val" else f"epoch {obj['epoch']}")
        buffer = io.BytesIO()
        real_save(obj, buffer, *args, **kwargs)
        data = buffer.getvalue()
        f.write(data[: len(data) // 2])
        f.flush()
        copy("during the temporary file")
        f.write(data[len(data) // 2 :])

    def syncing(fd):
        if saving_now[0]:  # the temporary file is whole, not yet on the disk for sure
            copy("after the temporary file")
        real_fsync(fd)

    def renaming(src, dst):
        if not saving_now[0]:
            return real_replace(src, dst)
        copy("before the rename")
        real_replace(src, dst)
        saving_now[0] = False
        copy("after the rename")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(files, "open", opening, raising=False)
        patch.setattr(torch, "save", saving)
        patch.setattr(os, "fsync", syncing)
        patch.setattr(os, "replace", renaming)
        start(tiny_spec(), tiny_data, run, quiet=True).fit()
    assert [s["label"] for s in saves] == list(SAVES)
    assert all(list(s["copies"]) == list(POINTS) for s in saves)
    return {"run": run, **{(s["label"], point): folder for s in saves for point, folder in s["copies"].items()}}


def test_the_copied_run_is_the_run_itself(killed, tiny_run):
    _assert_same_weights(killed["run"] / "checkpoints" / "last.pt", tiny_run / "checkpoints" / "last.pt")


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("save", SAVES)
def test_case_4_a_kill_at_any_point_of_a_checkpoint_save_resumes_or_restarts_cleanly(
        killed, tiny_run, tiny_data, save, point, tmp_path):
    folder = shutil.copytree(killed[(save, point)], tmp_path / "run")
    run = RunFolder(folder)
    half_written = point in POINTS[1:4]
    assert any(p.name.endswith(".pt.tmp") for p in run.last.parent.iterdir()) == half_written
    if not run.last.exists():  # killed before the first last.pt was in place: nothing to resume
        assert (save, point) in {(SAVES[0], p) for p in POINTS} | {(SAVES[1], p) for p in POINTS[:4]}
        assert main(["train", "--resume", str(folder)]) == 2
        start(load_pipeline(folder / "pipeline.yaml"), tiny_data, folder, quiet=True)
        assert _files(folder) == {"pipeline.yaml", "train.log"}  # what the killed run wrote is gone
        assert "started again from nothing" in run.train_log.read_text()
        return
    trainer = resume(folder, quiet=True)
    assert not [p for p in folder.rglob("*") if p.name.endswith(".tmp")]  # stale temporary files removed
    trainer.fit()
    for name in ("last.pt", "best.pt"):
        _assert_same_weights(folder / "checkpoints" / name, tiny_run / "checkpoints" / name)
    assert read_checkpoint(run.best)["threshold"] == read_checkpoint(tiny_run / "checkpoints" / "best.pt")["threshold"]
    assert _metrics(folder) == _metrics(tiny_run)


def test_case_4_a_real_kill_9_during_the_first_checkpoint_save_leaves_a_run_that_starts_again(
        tmp_path, tiny_data, tiny_run, capsys):
    run = tmp_path / "run"
    script = textwrap.dedent(f"""
        import io, os, signal, sys, torch
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from support import tiny_spec
        from recon.core.engine.train import start
        real = torch.save
        def dying(obj, f, *args, **kwargs):  # half of the first checkpoint, then kill -9
            buffer = io.BytesIO()
            real(obj, buffer)
            f.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        torch.save = dying
        start(tiny_spec(), {str(tiny_data)!r}, {str(run)!r}, quiet=True).fit()
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    killed = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert (run / "checkpoints" / ".best.pt.tmp").stat().st_size > 0 and not (run / "checkpoints" / "last.pt").exists()

    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "stopped before its first checkpoint" in err and f"recon train {run}/pipeline.yaml --out {run}" in err
    assert main(["train", str(run / "pipeline.yaml"), "--data", str(tiny_data), "--out", str(run), "--quiet"]) == 0
    assert not (run / "checkpoints" / ".best.pt.tmp").exists()
    _assert_same_weights(run / "checkpoints" / "last.pt", tiny_run / "checkpoints" / "last.pt")
    assert _metrics(run) == _metrics(tiny_run)


def test_a_run_of_checkpoint_version_1_resumes_with_its_epochs_renumbered(killed, tiny_run, tmp_path):
    """Before version 2 the run state counted epochs from 0 (metrics.jsonl and the best epoch)."""
    folder = shutil.copytree(killed[("last.pt, epoch 1", "after the rename")], tmp_path / "old")
    run = RunFolder(folder)
    old = torch.load(run.last, weights_only=True)
    old["version"], old["best"]["epoch"] = 1, old["best"]["epoch"] - 1
    torch.save(old, run.last)
    run.metrics.write_text("".join(json.dumps({**r, "epoch": r["epoch"] - 1}) + "\n" for r in run.read_metrics()))

    resume(folder, quiet=True).fit()
    _assert_same_weights(run.last, tiny_run / "checkpoints" / "last.pt")
    assert _metrics(folder) == _metrics(tiny_run)
    assert read_checkpoint(run.last)["best"] == read_checkpoint(tiny_run / "checkpoints" / "last.pt")["best"]
