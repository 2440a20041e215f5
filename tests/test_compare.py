"""recon compare: one table of the standard metrics across runs, in three formats."""

from __future__ import annotations

import csv
import io
import json

from recon.core.cli import main
from recon.core.evaluation.compare import compare, render


def _run(tmp_path, name: str, value: float, **extra):
    run = tmp_path / name
    run.mkdir()
    metrics = {"iou": value, "voxel_accuracy": 0.9, "chamfer_l1": None, "chamfer_l2": 0.01, "fscore_1pct": 0.3}
    report = {"pipeline": name, "samples": 10, "threshold": 0.4, "metrics": metrics, "raw": {"iou": value - 0.01},
              "trivial": {"all_empty": {"iou": 0.0}, "all_full": {"iou": 0.2}}, **extra}
    (run / "report.json").write_text(json.dumps(report))
    return run


def test_compare_formats(tmp_path):
    rows = compare([_run(tmp_path, "a", 0.7), _run(tmp_path, "b", 0.8, turns=8)])
    assert [r["iou"] for r in rows] == [0.7, 0.8]
    assert [r["turns"] for r in rows] == [1, 8]  # a report without turns averaged over none
    markdown = render(rows, "markdown").splitlines()
    assert (
        markdown[0].startswith("| run | pipeline | samples | turns |") and "IoU" in markdown[0] and len(markdown) == 4
    )
    assert "| 0.7000 |" in markdown[2] and "| - |" in markdown[2]  # undefined Chamfer shows as "-"
    table = list(csv.DictReader(io.StringIO(render(rows, "csv"))))
    assert table[1]["iou"] == "0.8" and table[0]["chamfer_l1"] == "" and table[0]["all_full_iou"] == "0.2"
    terminal = render(rows, "terminal")
    assert "IoU all-empty" in terminal and "0.8000" in terminal


def test_compare_cli_writes_a_file_and_names_a_missing_report(tmp_path, capsys):
    a, b = _run(tmp_path, "a", 0.7), _run(tmp_path, "b", 0.8)
    assert (
        main(["compare", str(a), str(b / "report.json"), "--format", "markdown", "--out", str(tmp_path / "t.md")]) == 0
    )
    assert (tmp_path / "t.md").read_text().count("\n") == 4
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(a), str(tmp_path / "empty")]) == 2
    assert "report.json does not exist; evaluate it first with `recon evaluate --run" in capsys.readouterr().err
