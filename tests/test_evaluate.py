"""Evaluation: report.json's keys, predictions.npz against the dataset, the threshold chosen on val."""

from __future__ import annotations

import json

import numpy as np
import pytest

from recon.core.cli import main
from recon.core.data import layout
from recon.core.evaluation import evaluate as ev
from recon.core.evaluation.metrics import iou
from recon.core.evaluation.thresholds import choose_threshold

REQUIRED = ("iou", "voxel_accuracy", "chamfer_l1", "chamfer_l2", "fscore_1pct", "precision_occupied",
            "recall_occupied", "f1_occupied", "confusion", "per_kind", "threshold", "samples")


@pytest.fixture(scope="module")
def evaluated(tiny_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluated")
    assert main(["evaluate", "--run", str(tiny_run), "--out", str(out), "--save-predictions", "--quiet"]) == 0
    return out


def test_report_json_has_the_standard_metrics(evaluated):
    report = json.loads((evaluated / "report.json").read_text())
    for key in REQUIRED:
        assert key in report["metrics"], key
        assert key in report["raw"], key
    assert report["split"] == "test" and report["samples"] == 6
    assert np.array(report["confusion"]).sum() == 6 * 16**3
    assert set(report["sweep"]["raw"]) == set(report["sweep"]["postproc"]) == {"0.2", "0.3", "0.4", "0.5", "0.6"}
    assert report["trivial"]["all_empty"]["iou"] == 0.0
    assert 0 < report["trivial"]["all_full"]["iou"] < 1
    assert report["per_views"]["5"]["iou"] == report["metrics"]["iou"]
    assert report["threshold_info"]["source"] == "val"


def test_predictions_recompute_the_reported_iou(evaluated, tiny_data):
    report = json.loads((evaluated / "report.json").read_text())
    with np.load(evaluated / "predictions.npz") as npz:
        ids, occupancy, probabilities = npz["ids"], npz["occupancy"], npz["probabilities"]
    assert occupancy.dtype == bool and probabilities.dtype == np.float16
    assert occupancy.shape == probabilities.shape == (6, 16, 16, 16)
    truth = np.stack([layout.read_voxels(tiny_data, str(sid)) for sid in ids])
    assert iou(occupancy, truth).mean() == pytest.approx(report["metrics"]["iou"], abs=1e-12)
    raw = iou(probabilities.astype(np.float32) >= report["threshold"], truth).mean()
    assert raw == pytest.approx(report["raw"]["iou"], abs=0.02)  # float16 storage moves a few voxels at most


def test_val_threshold_is_chosen_on_val_not_test(tiny_run, tiny_data, monkeypatch):
    from recon.core.run.checkpoint import load_model
    from recon.core.run.device import pick_device

    spec, model, payload = load_model(tiny_run / "checkpoints" / "best.pt")
    opened = []
    loader = ev._loader
    monkeypatch.setattr(ev, "_loader", lambda s, root, split: opened.append(split) or loader(s, root, split))
    payload = {k: v for k, v in payload.items() if k != "threshold_source"}  # force a fresh choice
    chosen = ev.resolve_threshold(model, spec, payload, tiny_data, pick_device("cpu"))
    assert opened == ["val"]
    sweep = {float(k): v for k, v in chosen["val_sweep"].items()}
    assert chosen["threshold"] == choose_threshold(sweep) and chosen["source"] == "val"
    # The one stored in best.pt at the end of training is the same choice.
    assert chosen["threshold"] == load_model(tiny_run / "checkpoints" / "best.pt")[2]["threshold"]


def test_declared_threshold_is_used_as_is(tiny_run, tiny_data):
    from recon.core.run.checkpoint import load_model

    spec, model, payload = load_model(tiny_run / "checkpoints" / "best.pt")
    spec = spec.model_copy(update={"eval": spec.eval.model_copy(update={"threshold": 0.35})})
    assert ev.resolve_threshold(model, spec, payload, tiny_data, None) == {
        "threshold": 0.35, "source": "pipeline", "val_sweep": None}


def test_evaluate_errors(tmp_path, tiny_run, capsys):
    assert main(["evaluate", "--run", str(tmp_path)]) == 2
    assert "is not a training run: checkpoints/best.pt is missing" in capsys.readouterr().err
    assert main(["evaluate"]) == 2
    assert "exactly one of --run RUN or --checkpoint CKPT" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text(json.dumps({"resolution": 32, "views": ["front"], "split": {}}))
    assert main(["evaluate", "--run", str(tiny_run), "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "does not match" in err and "32^3" in err and "no left, right, back, top view" in err


def test_evaluate_with_symmetries_averages_the_turns(tiny_run, evaluated, tmp_path, monkeypatch):
    from recon.core.run import predict as loop

    calls = []
    turned = loop.turned_probabilities
    monkeypatch.setattr(loop, "turned_probabilities", lambda run, batch: calls.append(1) or turned(run, batch))
    assert main(["evaluate", "--run", str(tiny_run), "--out", str(tmp_path), "--symmetries", "--save-predictions",
                 "--quiet"]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    plain = json.loads((evaluated / "report.json").read_text())
    assert report["turns"] == 8 and plain["turns"] == 1
    # The threshold stored in best.pt was chosen without the turns: chosen again, on val.
    assert report["threshold_info"]["source"] == "val" and report["threshold_info"]["val_sweep"] is not None
    assert calls and report["samples"] == plain["samples"]
    # A barely trained model is not symmetric: its averaged probabilities differ from its own.
    with np.load(tmp_path / "predictions.npz") as a, np.load(evaluated / "predictions.npz") as b:
        assert list(a["ids"]) == list(b["ids"]) and not np.array_equal(a["probabilities"], b["probabilities"])


def test_symmetries_need_the_tables_views():
    from recon.core import load_pipeline

    spec = load_pipeline("recon_lift_cpu", ["eval.symmetries=true"])
    assert ev.turns(spec) == 8
    assert ev.turns(load_pipeline("recon_lift_cpu", ["eval.symmetries=false"])) == 1
    spec = spec.model_copy(update={"data": spec.data.model_copy(update={"views": ["front", "r2n2_00"]})})
    with pytest.raises(ev.PipelineError, match="eval.symmetries: view 'r2n2_00' has no camera .* set it to false"):
        ev.turns(spec)
