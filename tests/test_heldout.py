"""The held-out sets (``recon evaluate --split NAME``, docs/generalisation.md): made with the checkpoint's own data
settings and the set's kinds, appearance and seed, evaluated whole into report-<NAME>.json beside the run's own
report, with the visual hull of the true masks set beside the model per kind; an unknown split exits 2."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from recon.core.cli import main
from recon.core.config.data import HELDOUT_FAMILIES, HELDOUT_SETS, KIND_MIXES, PROCEDURAL_KINDS, SHAPE_KINDS, DataSpec
from recon.core.contracts.geometry import visual_hull
from recon.core.data import layout
from recon.core.evaluation.metrics import iou
from recon.core.run.checkpoint import load_model
from recon.core.run.datasets import heldout_test_set

DOCS = Path(__file__).resolve().parent.parent / "docs" / "generalisation.md"


def _small(monkeypatch, name: str, samples: int) -> None:
    """The set as declared, but only ``samples`` of it: the tests' CPU budget (the seed and kinds are the set's)."""
    monkeypatch.setitem(HELDOUT_SETS, name, dataclasses.replace(HELDOUT_SETS[name], samples=samples))


def test_training_mix_leaves_the_held_out_families_out():
    assert set(HELDOUT_FAMILIES) < set(PROCEDURAL_KINDS)
    assert DataSpec(kinds="procedural-train").kinds == [k for k in PROCEDURAL_KINDS if k not in HELDOUT_FAMILIES]
    assert DataSpec(kinds="procedural").kinds == list(PROCEDURAL_KINDS)  # all ten
    assert HELDOUT_SETS["heldout-families"].kinds == HELDOUT_FAMILIES
    assert not set(KIND_MIXES["procedural-train"]) & set(HELDOUT_SETS["heldout-families"].kinds)


def _hull_per_kind(root: Path, views) -> dict[str, float]:
    manifest = layout.read_manifest(root)
    ious: dict[str, list[float]] = {}
    for sid in manifest["split"]["test"]:
        sample = layout.read_sample(root, sid, views, load_points=False)
        hull = visual_hull(sample.masks, sample.voxels.shape[0])
        ious.setdefault(sample.meta["kind"], []).append(float(iou(hull[None], sample.voxels[None] > 0)[0]))
    return {kind: float(np.mean(v)) for kind, v in ious.items()}


def test_heldout_families_report_sets_the_hull_beside_the_model_per_kind(tiny_run, tmp_path, monkeypatch):
    _small(monkeypatch, "heldout-families", 6)
    out, data = tmp_path / "out", tmp_path / "heldout"
    out.mkdir()
    (out / "report.json").write_text("the run's own report\n")
    assert main(["evaluate", "--run", str(tiny_run), "--split", "heldout-families", "--against-hull", "--out",
                 str(out), "--data", str(data), "--quiet"]) == 0
    assert (out / "report.json").read_text() == "the run's own report\n"  # never over the run's own report
    report = json.loads((out / "report-heldout-families.json").read_text())
    assert report["split"] == "heldout-families" and report["samples"] == 6
    assert set(report["per_kind"]) == set(HELDOUT_FAMILIES)
    assert report["heldout"]["seed"] == HELDOUT_SETS["heldout-families"].seed

    # The set is the checkpoint's data settings with the set's kinds, seed and appearance, every sample in test.
    spec = load_model(tiny_run / "checkpoints" / "best.pt")[0]
    manifest = layout.read_manifest(data)
    assert (manifest["resolution"], manifest["image_size"], manifest["views"], manifest["pose"]) == \
        (spec.data.resolution, spec.data.image_size, list(spec.data.views), spec.data.pose)
    assert manifest["kinds"] == list(HELDOUT_FAMILIES) and manifest["seed"] == 3201
    assert len(manifest["split"]["test"]) == 6 and not manifest["split"]["train"] + manifest["split"]["val"]

    # The hull's figures are those of the true masks' hull, per kind, beside the model's own.
    hull = report["hull"]
    expected = _hull_per_kind(data, spec.data.views)
    assert set(hull["per_kind"]) == set(HELDOUT_FAMILIES)
    for kind, row in hull["per_kind"].items():
        assert row["hull"] == pytest.approx(expected[kind], abs=1e-6), kind
        assert row["model"] == report["per_kind"][kind]["iou"]
        assert row["lead"] == pytest.approx(row["model"] - row["hull"])
    assert hull["iou"] == pytest.approx(np.mean([expected[k] for k in HELDOUT_FAMILIES]), abs=1e-6)  # 2 a kind
    page = (out / "report-heldout-families.html").read_text()
    assert "beside the visual hull of the true masks" in page and "held-out set heldout-families" in page


def test_second_appearance_is_the_eight_in_the_held_out_look_and_is_reused(tiny_run, tmp_path, monkeypatch):
    _small(monkeypatch, "second-appearance", 8)
    spec = load_model(tiny_run / "checkpoints" / "best.pt")[0]
    read, root = heldout_test_set(spec, "second-appearance", tmp_path / "set", progress=False)
    assert read.data.source.type == "folder" and read.data.appearance == "foreign"
    metas = [layout.read_meta(root, sid) for sid in layout.read_manifest(root)["split"]["test"]]
    assert sorted(m["kind"] for m in metas) == sorted(SHAPE_KINDS)
    assert {m["appearance"] for m in metas} == {"foreign"}
    files = sorted((root / layout.SAMPLES).rglob("*"))
    first = [f.stat().st_mtime_ns for f in files]
    heldout_test_set(spec, "second-appearance", root, progress=False)  # made once, then reused as it is
    assert [f.stat().st_mtime_ns for f in files] == first


def test_an_unknown_split_exits_2_naming_the_known_ones(tiny_run, tmp_path, capsys):
    assert main(["evaluate", "--run", str(tiny_run), "--split", "held-out", "--out", str(tmp_path)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "unknown split 'held-out'" in err and "train, val, test" in err
    assert "heldout-families" in err and "second-appearance" in err
    assert not list(tmp_path.iterdir())


def test_the_docs_state_each_set_as_declared():
    text = DOCS.read_text()
    for name, held in HELDOUT_SETS.items():
        row = re.search(rf"^\| `{name}` \|(.*)$", text, re.MULTILINE)
        assert row, name
        cells = [c.strip() for c in row.group(1).split("|")]
        assert cells[:4] == [", ".join(f"`{k}`" for k in held.kinds), f"`{held.appearance}`", str(held.seed),
                             str(held.samples)], name
