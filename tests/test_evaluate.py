"""Evaluation: report.json's keys, predictions.npz against the dataset, the threshold chosen on val."""

from __future__ import annotations

import html
import json

import numpy as np
import pytest
import yaml

from recon.core import build_model, load_pipeline
from recon.core.cli import main
from recon.core.data import layout
from recon.core.evaluation import evaluate as ev
from recon.core.evaluation.metrics import iou
from recon.core.evaluation.thresholds import choose_threshold
from recon.core.run.checkpoint import save_checkpoint

from support import TINY_HULL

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
    monkeypatch.setattr(ev, "_loader", lambda s, root, split, *a: opened.append(split) or loader(s, root, split, *a))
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


def test_symmetries_need_the_tables_views_or_a_fuser_that_reads_cameras():
    from recon.core import load_pipeline

    spec = load_pipeline("recon_lift_cpu", ["eval.symmetries=true"])
    assert ev.turns(spec) == 8
    assert ev.turns(load_pipeline("recon_lift_cpu", ["eval.symmetries=false"])) == 1
    # Views of their own cameras: the lift fuser follows turned cameras, the paper's attention does not.
    assert ev.turns(load_pipeline("recon_lift_r2n2_cpu", ["eval.symmetries=true"])) == 8
    spec = load_pipeline("enhanced_pix2vox_cpu", ["eval.symmetries=true", "data.views=[front, r2n2_00]"])
    with pytest.raises(ev.PipelineError, match="eval.symmetries: view 'r2n2_00' is none of the conventions' five, so "
                                               "a turn must turn the cameras, and fuser 'attention' does not read"):
        ev.turns(spec)


def test_near_trivial_models_are_named_so():
    confusion = [[0, 900], [0, 100]]  # every voxel called occupied: 10% of them are
    metrics = {"iou": 0.105, "confusion": confusion}
    trivial = {"all_full": {"iou": 0.100}, "all_empty": {"iou": 0.0}}
    [warning] = ev.trivial_warnings(metrics, trivial)
    assert warning == ("the model's IoU 0.1050 is within 0.02 of the all-full predictor's (0.1000): it does no "
                       "better than calling every voxel occupied (it marks 100.0% of the voxels occupied); an "
                       "undertrained model, not a result")
    assert ev.trivial_warnings({"iou": 0.5, "confusion": confusion}, trivial) == []
    [empty] = ev.trivial_warnings({"iou": 0.01, "confusion": [[1000, 0], [100, 0]]}, trivial)
    assert "of the all-empty predictor's (0.0000): it does no better than calling every voxel empty (it marks " \
           "0.0% of the voxels occupied)" in empty


def test_a_model_that_calls_every_voxel_occupied_is_warned_of_everywhere(tmp_path, tiny_data, capsys):
    # The visual hull's decoder with its level below every value: every voxel occupied.
    spec = load_pipeline("visual_hull", TINY_HULL + ["model.decoder.params.level=-1"])
    checkpoint = save_checkpoint(tmp_path / "full.pt", spec=spec, model=build_model(spec), data_root=str(tiny_data))
    assert main(["evaluate", "--checkpoint", str(checkpoint)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["metrics"]["iou"] == report["trivial"]["all_full"]["iou"]
    [warning] = report["warnings"]
    assert "within 0.02 of the all-full predictor's" in warning and "it marks 100.0% of the voxels occupied" in warning
    assert f"<b>warning:</b> {html.escape(warning)}" in (tmp_path / "report.html").read_text()
    assert f"warning: {warning}" in " ".join(capsys.readouterr().err.split())


def test_report_json_holds_the_resolved_pipeline(evaluated, tiny_run):
    report = json.loads((evaluated / "report.json").read_text())
    assert report["settings"] == yaml.safe_load((tiny_run / "pipeline.yaml").read_text())
