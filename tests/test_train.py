"""Training: exact resumption, Ctrl-C, a non-finite loss, checkpoints, and the CLI's user errors."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from recon.core import load_pipeline
from recon.core.cli import main
from recon.core.contracts.geometry import VIEW_NAMES
from recon.core.data import layout
from recon.core.engine.train import Interrupted, NonFiniteLoss, resume, start
from recon.core.run.checkpoint import read_checkpoint

from support import TINY, TINY_HULL, make_dataset, tiny_spec

TIMING = {"seconds", "samples_per_s", "time_data", "time_forward", "time_backward", "time_val"}


def _weights(run) -> dict[str, torch.Tensor]:
    return read_checkpoint(run / "checkpoints" / "last.pt")["model"]


def _metrics(run) -> list[dict]:
    lines = (run / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in lines]


def _interrupt_at(event: str, epoch: int, step: int):
    def callback(name, trainer):
        if name == event and trainer.epoch == epoch and trainer.step == step:
            raise KeyboardInterrupt
    return callback


def _interrupt_mid_window(trainer, calls: int) -> None:
    """Ctrl-C inside the ``calls``-th batch, after its forward pass moved the batch-norm statistics."""
    original, seen = trainer._train_batch, [0]

    def batch(batches, size):
        seen[0] += 1
        if seen[0] == calls:
            next(batches)
            trainer.model(torch.zeros(4, 5, 3, 32, 32) + 3.0)  # moves every running mean
            raise KeyboardInterrupt
        return original(batches, size)

    trainer._train_batch = batch


@pytest.mark.parametrize("where", ["after an epoch", "after an optimiser step", "inside an accumulation window"])
def test_resume_gives_the_same_weights_and_metrics(tmp_path, tiny_data, tiny_run, where, capsys):
    if where == "after an epoch":
        trainer = start(tiny_spec(), tiny_data, tmp_path / "run", callbacks=[_interrupt_at("epoch", 1, 0)])
    elif where == "after an optimiser step":
        trainer = start(tiny_spec(), tiny_data, tmp_path / "run", callbacks=[_interrupt_at("step", 1, 1)])
    else:
        trainer = start(tiny_spec(), tiny_data, tmp_path / "run")
        _interrupt_mid_window(trainer, calls=5)  # epoch 2, first window, second batch
    with pytest.raises(Interrupted):
        trainer.fit()
    err = capsys.readouterr().err
    assert "Resume with: recon train --resume" in err and "last.pt" in err
    assert len(_metrics(tmp_path / "run")) == 1

    resume(tmp_path / "run", quiet=True).fit()
    reference, resumed = _weights(tiny_run), _weights(tmp_path / "run")
    assert reference.keys() == resumed.keys()
    for name in reference:
        assert torch.equal(reference[name], resumed[name]), name
    assert _metrics(tmp_path / "run") == _metrics(tiny_run)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, tiny_data):
    def poison(event, trainer):
        if event == "epoch":
            with torch.no_grad():
                next(trainer.model.decoder.parameters()).fill_(float("nan"))

    trainer = start(tiny_spec(), tiny_data, tmp_path / "run", quiet=True, callbacks=[poison])
    with pytest.raises(NonFiniteLoss, match=r"the loss became nan at epoch 2, step 1 .*last good state"):
        trainer.fit()
    last = read_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert last["epoch"] == 1 and last["step"] == 0
    assert all(torch.isfinite(v).all() for v in last["model"].values() if v.is_floating_point())


def test_checkpoint_holds_the_training_state_and_loads_safely(tiny_run):
    ckpt = torch.load(tiny_run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    for key in ("model", "optimizer", "scheduler", "scaler", "rng", "epoch", "pipeline", "plugins"):
        assert key in ckpt
    assert ckpt["epoch"] == 2 and ckpt["pipeline"]["train"]["epochs"] == 2
    best = read_checkpoint(tiny_run / "checkpoints" / "best.pt")
    assert best["threshold_source"] == "val" and best["threshold"] in best["val_sweep_of"]
    assert (tiny_run / "pipeline.yaml").is_file()
    record = json.loads((tiny_run / "metrics.jsonl").read_text().splitlines()[0])
    for key in ("loss", "terms", "val_loss", "val_iou", "val_accuracy", "lr", "seconds"):
        assert key in record
    assert set(record["terms"]) == {"bce", "dice", "focal", "iou"}


def test_early_stopping_ends_the_run(tmp_path, tiny_data):
    trainer = start(
        tiny_spec("train.epochs=6", "train.early_stopping_patience=1"), tiny_data, tmp_path / "run", quiet=True
    )
    validate = trainer._validate
    trainer._validate = lambda: {**validate(), "val_iou": 0.5}  # never better after the first epoch
    result = trainer.fit()
    assert result.stopped == "early stopping" and result.epochs == 2 and result.best_epoch == 1


def _cli_error(argv, capsys) -> str:
    assert main(argv) == 2
    return capsys.readouterr().err


def _sets(overrides) -> list[str]:
    return [a for s in overrides for a in ("--set", s)]


def _strict_json(line: str) -> dict:
    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")
    return json.loads(line, parse_constant=refuse)


def test_case_3_blown_up_weights_are_never_saved(tmp_path, tiny_data, capsys):
    run = tmp_path / "run"
    err = _cli_error(["train", "enhanced_pix2vox_cpu", "--data", str(tiny_data), "--out", str(run),
                      *_sets(TINY + ["train.lr=1e30", "train.max_steps_per_epoch=1"])], capsys)
    assert "error: the val loss became nan after epoch 1; training stopped before saving it, and no checkpoint " \
           "was written yet. Try a lower train.lr" in err
    assert not (run / "checkpoints" / "last.pt").exists() and not (run / "checkpoints" / "best.pt").exists()
    records = [_strict_json(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1] and records[0]["val_loss"] is None  # JSON's null, not a bare NaN
    # Nothing was kept, so the folder starts again as a new run would.
    assert main(["train", str(run / "pipeline.yaml"), "--data", str(tiny_data), "--out", str(run), "--quiet",
                 "--set", "train.lr=0.001"]) == 0


def test_case_3_weights_that_are_not_finite_are_not_saved_at_an_interruption(tmp_path, tiny_data):
    def poison_then_interrupt(event, trainer):
        if event == "step" and trainer.epoch == 1:
            with torch.no_grad():
                next(trainer.model.decoder.parameters()).fill_(float("inf"))
            raise KeyboardInterrupt

    trainer = start(tiny_spec(), tiny_data, tmp_path / "run", quiet=True, callbacks=[poison_then_interrupt])
    with pytest.raises(NonFiniteLoss, match=r"weight tensor\(s\) of the model are not finite .* they were not saved, "
                                            r"and .*last.pt holds the last good state \(at the start of epoch 2\)"):
        trainer.fit()
    last = read_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert last["epoch"] == 1 and last["step"] == 0
    assert all(torch.isfinite(v).all() for v in last["model"].values() if v.is_floating_point())


def test_case_7_resume_on_another_dataset_is_checked_as_run_checks_it(tmp_path, tiny_run, capsys):
    run = shutil.copytree(tiny_run, tmp_path / "run")
    other = make_dataset(tmp_path / "other", count=4)  # 32^3 grids, not the 16^3 of the run's pipeline
    ids = [layout.sample_id(i) for i in range(4)]
    layout.write_manifest(other, {"resolution": 32, "views": list(VIEW_NAMES),
                                  "split": {"train": ids[:2], "val": ids[2:3], "test": ids[3:]}})
    before = (run / "metrics.jsonl").read_text()
    err = _cli_error(["train", "--resume", str(run), "--data", str(other)], capsys)
    assert (f"error: dataset {other} does not match the pipeline's data section: its grids are 32^3, the "
            "pipeline's data.resolution is 16. Point --data at a dataset made with these settings") in err
    assert (run / "metrics.jsonl").read_text() == before


def test_case_13a_a_pipeline_with_nothing_to_train_says_so(tmp_path, tiny_data, capsys):
    assert main(["train", "visual_hull", "--data", str(tiny_data), "--out", str(tmp_path / "hull"),
                 *_sets(TINY_HULL)]) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("nothing to train: val IoU 0.") and "of the model as built, threshold 0.5" in last
    assert "epoch" not in last


def test_cli_errors_are_clear(tmp_path, tiny_data, tiny_run, capsys):
    err = _cli_error(["train", "--resume", str(tmp_path / "nowhere")], capsys)
    assert "run folder" in err and "does not exist" in err
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    err = _cli_error(["evaluate", "--checkpoint", str(tmp_path / "junk.pt")], capsys)
    assert "junk.pt is not a checkpoint" in err
    sets = [a for s in TINY for a in ("--set", s)] + [
        "--set",
        "data.resolution=32",
        "--set",
        "model.decoder.params.resolution=32",
    ]
    err = _cli_error(["train", "enhanced_pix2vox_cpu", "--data", str(tiny_data), *sets], capsys)
    assert "does not match" in err and "16^3" in err
    err = _cli_error(
        ["train", "--out", str(tiny_run), "enhanced_pix2vox_cpu", *[a for s in TINY for a in ("--set", s)]], capsys
    )
    assert "already holds a training run" in err


def test_a_stage_refusing_its_parameters_stops_a_run_before_its_dataset_is_made(tmp_path, capsys):
    data = tmp_path / "not_yet"
    err = _cli_error(
        [
            "run",
            "--pipeline",
            "recon_lift_cpu",
            "--data",
            str(data),
            "--out",
            str(tmp_path / "run"),
            "--set",
            "model.fuser.params.intervals=false",
        ],
        capsys,
    )
    assert ("model.fuser.params\n  - exits sets where the intervals' rays leave the object, "
            "and intervals is false\n") in err
    assert not data.exists() and not (tmp_path / "run").exists()


def test_recon_run_does_the_whole_job(tmp_path, tiny_data, capsys):
    sets = [a for s in TINY + ["train.epochs=1"] for a in ("--set", s)]
    assert (
        main(
            [
                "run",
                "--pipeline",
                "enhanced_pix2vox_cpu",
                "--data",
                str(tiny_data),
                "--out",
                str(tmp_path / "run"),
                *sets,
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "test IoU" in err and "all-empty predictor 0.0000" in err and "all-full predictor" in err
    for name in (
        "pipeline.yaml",
        "metrics.jsonl",
        "checkpoints/last.pt",
        "checkpoints/best.pt",
        "report.json",
        "report.html",
    ):
        assert (tmp_path / "run" / name).is_file(), name


@pytest.mark.parametrize("native", [True, False])
def test_cpu_bfloat16_auto_follows_what_the_cpu_computes_natively(monkeypatch, native):
    from recon.core.run import device as dev

    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: {"avx512_bf16": native, "amx_bf16": False})
    cpu = torch.device("cpu")
    auto = load_pipeline("recon_lift_cpu", ["train.amp=true", "train.amp_cpu_bfloat16=auto"]).train
    assert dev.amp_dtype(auto, cpu) == (torch.bfloat16 if native else None)
    assert dev.precision_note(auto, cpu) == (
        "training on cpu in bfloat16 autocast (train.amp_cpu_bfloat16 auto: this CPU has native bfloat16)"
        if native
        else "training on cpu in float32 (train.amp_cpu_bfloat16 auto: this CPU has no native bfloat16)"
    )
    # Asked for outright, bfloat16 is used on any CPU; amp off is float32 whatever the setting.
    assert (
        dev.amp_dtype(load_pipeline("recon_lift_cpu", ["train.amp=true", "train.amp_cpu_bfloat16=true"]).train, cpu)
        == torch.bfloat16
    )
    assert (
        dev.amp_dtype(load_pipeline("recon_lift_cpu", ["train.amp=false", "train.amp_cpu_bfloat16=auto"]).train, cpu)
        is None
    )
    with pytest.raises(Exception, match="amp_cpu_bfloat16"):
        load_pipeline("recon_lift_cpu", ["train.amp_cpu_bfloat16=sometimes"])


def test_a_weight_average_follows_the_weights_by_its_decay():
    from recon.core.engine.average import WeightAverage

    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    average = WeightAverage(model, decay=0.9)
    before = {k: v.clone() for k, v in average.model.state_dict().items()}
    with torch.no_grad():
        model[0].weight.add_(1.0)
    model.train()(torch.randn(4, 3))  # moves the batch-norm statistics and counts a batch
    average.update(model)
    decay = 2 / 11  # the ramp (1 + n) / (10 + n) after n = 1 update, below 0.9
    now = model.state_dict()
    for key, value in average.model.state_dict().items():
        if key.endswith("num_batches_tracked"):
            assert int(value) == 1
        else:
            torch.testing.assert_close(value, decay * before[key] + (1 - decay) * now[key])
    assert not any(p.requires_grad for p in average.model.parameters())
    for _ in range(200):
        average.update(model)
    torch.testing.assert_close(average.model[0].weight, model[0].weight)


def test_a_run_with_a_weight_average_keeps_it_and_resumes_exactly(tmp_path, tiny_data):
    reference = tmp_path / "reference"
    start(tiny_spec("train.ema=0.5"), tiny_data, reference, quiet=True).fit()
    last = read_checkpoint(reference / "checkpoints" / "last.pt")
    # The checkpoint's model is the average, and the weights that trained are kept beside it.
    assert last["average_updates"] == 4  # 2 epochs of 2 optimiser steps
    assert any(not torch.equal(last["model"][k], last["trained_model"][k]) for k in last["model"])
    trainer = start(tiny_spec("train.ema=0.5"), tiny_data, tmp_path / "run", callbacks=[_interrupt_at("step", 1, 1)])
    with pytest.raises(Interrupted):
        trainer.fit()
    resume(tmp_path / "run", quiet=True).fit()
    resumed = read_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    for key in ("model", "trained_model"):
        for name, value in last[key].items():
            assert torch.equal(value, resumed[key][name]), (key, name)
    assert _metrics(tmp_path / "run") == _metrics(reference)


def test_train_init_starts_from_a_checkpoints_weights_and_says_so(tmp_path, tiny_data, tiny_run, capsys):
    best = tiny_run / "checkpoints" / "best.pt"
    trainer = start(tiny_spec(f"train.init={best}", "train.epochs=1", "train.max_steps_per_epoch=1"), tiny_data,
                    tmp_path / "run")
    kept = read_checkpoint(best)
    ours = trainer.model.state_dict()
    assert ours.keys() == kept["model"].keys()
    for name, value in kept["model"].items():
        assert torch.equal(ours[name], value), name
    trainer.fit()
    said = f"weights from {best}: pipeline 'enhanced_pix2vox_cpu', epoch {kept['epoch']}, val IoU "
    assert said in capsys.readouterr().err and said in (tmp_path / "run" / "train.log").read_text()


@pytest.mark.parametrize("bad", ["another model", "no file"])
def test_train_init_that_does_not_fit_stops_a_run_before_its_dataset_is_made(tmp_path, tiny_run, capsys, bad):
    data = tmp_path / "not_yet"
    init = tiny_run / "checkpoints" / ("best.pt" if bad == "another model" else "nowhere.pt")
    err = _cli_error(["run", "--pipeline", "enhanced_pix2vox_cpu", "--data", str(data), "--out", str(tmp_path / "run"),
                      *_sets(TINY + [f"train.init={init}", "model.fuser.params.hidden=16"])], capsys)
    if bad == "another model":
        assert (f"error: train.init: the weights in {init} (pipeline 'enhanced_pix2vox_cpu') do not fit this "
                "pipeline's model: ") in err
        assert "of another shape (e.g. fuser." in err and "start from a checkpoint of the same model" in err
    else:
        assert f"error: checkpoint {init} does not exist" in err
    assert not data.exists() and not (tmp_path / "run").exists()
