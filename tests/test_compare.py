"""recon compare: one table of the standard metrics across runs, in three formats."""

from __future__ import annotations

import csv
import io
import json

import yaml

from recon.core.cli import main
from recon.core.evaluation.compare import COLUMNS, compare, render

from support import tiny_spec

COLUMN_INDEX = {key: i for i, (key, _) in enumerate(COLUMNS)}


def _run(tmp_path, name: str, value: float, metrics_extra=(), **extra):
    run = tmp_path / name
    run.mkdir()
    metrics = {"iou": value, "voxel_accuracy": 0.9, "chamfer_l1": None, "chamfer_l2": 0.01, "fscore_1pct": 0.3,
               **dict(metrics_extra)}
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
        markdown[0].startswith("| run | pipeline | samples | turns |") and "IoU" in markdown[0] and len(markdown) == 5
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
    assert (tmp_path / "t.md").read_text().count("\n") == 5  # header, rule, two runs, the best values
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(a), str(tmp_path / "empty")]) == 2
    assert "report.json does not exist; evaluate it first with `recon evaluate --run" in capsys.readouterr().err


def test_compare_marks_the_best_value_of_each_metric(tmp_path):
    # b has the higher IoU, a the lower (better) Chamfer L2: each is best at one.
    rows = compare([_run(tmp_path, "a", 0.7), _run(tmp_path, "b", 0.8, metrics_extra={"chamfer_l2": 0.02})])
    markdown = render(rows, "markdown").splitlines()
    cells = {name: line.split(" | ") for name, line in zip("ab", markdown[2:4])}
    iou, chamfer = COLUMN_INDEX["iou"], COLUMN_INDEX["chamfer_l2"]
    assert cells["b"][iou] == "**0.8000**" and cells["a"][iou] == "0.7000"
    assert cells["a"][chamfer] == "**0.0100**" and cells["b"][chamfer] == "0.0200"
    best = markdown[4].split(" | ")
    assert best[0] == "| best" and best[iou] == "0.8000" and best[chamfer] == "0.0100"
    terminal = render(rows, "terminal")
    iou_line = next(line for line in terminal.splitlines() if line.startswith("│ IoU  "))
    assert iou_line.split("│")[-2].strip() == "0.8000"  # the best column


def test_compare_shows_the_settings_that_differ(tmp_path):
    settings = tiny_spec().model_dump(mode="json")
    other = tiny_spec("train.lr=0.01", "model.decoder.params.hidden=32").model_dump(mode="json")
    a = _run(tmp_path, "a", 0.7, settings=settings)
    b = _run(tmp_path, "b", 0.8, settings=other)
    old = _run(tmp_path, "old", 0.75)  # a report from before reports held the settings: its pipeline.yaml
    (old / "pipeline.yaml").write_text(yaml.safe_dump(settings))
    rows = compare([a, b, old])
    terminal = render(rows, "terminal")
    assert "settings that differ" in terminal
    lines = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:-1]]
             for line in terminal.splitlines() if line.startswith("│ train.lr") or line.startswith("│ model.")}
    assert lines == {"train.lr": ["0.001", "0.01", "0.001"], "model.decoder.params.hidden": ["64", "32", "64"]}
    table = list(csv.DictReader(io.StringIO(render(rows, "csv"))))
    assert [r["train.lr"] for r in table] == ["0.001", "0.01", "0.001"]
    markdown = render(rows, "markdown")
    assert "| train.lr | 0.001 | 0.01 | 0.001 |" in markdown
    assert "settings that differ" not in render(compare([a, old]), "terminal")
    assert "the runs' settings are all the same" in render(compare([a, old]), "terminal")
