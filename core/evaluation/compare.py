"""One table of the standard metrics across runs, read from their report.json files, with the best
value of each metric and the settings in which the runs differ."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Optional, Sequence

import yaml

from ..config.loader import key_paths
from ..contracts.errors import DataError
from ..contracts.files import read_json
from .report import STANDARD_METRICS

COLUMNS: tuple[tuple[str, str], ...] = (
    ("run", "run"), ("pipeline", "pipeline"), ("samples", "samples"), ("turns", "turns"), ("threshold", "threshold"),
    *STANDARD_METRICS,
    ("raw_iou", "IoU (raw)"), ("all_empty_iou", "IoU all-empty"), ("all_full_iou", "IoU all-full"),
)
# The columns that have a best value, and the direction of each: distances are better small.
RANKED: tuple[str, ...] = (*(key for key, _ in STANDARD_METRICS), "raw_iou")
LOWER_IS_BETTER = frozenset({"chamfer_l1", "chamfer_l2", "chamfer_l1_voxels"})


def _report_file(path: Path) -> Path:
    return path / "report.json" if path.is_dir() else path


def read_report(path: Path) -> dict[str, Any]:
    """The report of a run folder (its report.json) or a report file itself."""
    path = Path(path)
    file = _report_file(path)
    if not file.is_file():
        hint = f"; evaluate it first with `recon evaluate --run {path}`" if path.is_dir() else ""
        raise DataError(f"{file} does not exist{hint}")
    report = read_json(file, what="a recon report")
    if "metrics" not in report:
        raise DataError(f"{file} is not a recon report (no 'metrics' object)")
    return report


def _settings(path: Path, report: dict[str, Any]) -> Optional[dict[str, Any]]:
    """The run's resolved pipeline as ``{key.path: value}``: from the report, or (a report written
    before reports held it) from the pipeline.yaml of its run folder; None when neither is there."""
    pipeline = report.get("settings")
    if pipeline is None:
        beside = _report_file(Path(path)).parent / "pipeline.yaml"
        pipeline = yaml.safe_load(beside.read_text()) if beside.is_file() else None
    return key_paths(pipeline) if isinstance(pipeline, dict) else None


def compare(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """One row per run: ``{column key: value}`` for the keys of :data:`COLUMNS`, and its ``settings``."""
    rows = []
    for path in paths:
        r = read_report(path)
        row = {"run": str(path), "pipeline": r.get("pipeline"), "samples": r.get("samples"),
               # reports written before eval.symmetries averaged over none
               "turns": r.get("turns", 1), "threshold": r.get("threshold")}
        row.update({key: r["metrics"].get(key) for key, _ in STANDARD_METRICS})
        row["raw_iou"] = r.get("raw", {}).get("iou")
        for name in ("all_empty", "all_full"):
            row[f"{name}_iou"] = r.get("trivial", {}).get(name, {}).get("iou")
        row["settings"] = _settings(path, r)
        rows.append(row)
    return rows


def _defined(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def best_values(rows: list[dict[str, Any]]) -> dict[str, float]:
    """``{column: best value}`` of each ranked column that some run has a value for."""
    best = {}
    for key in RANKED:
        values = [row[key] for row in rows if _defined(row[key])]
        if values:
            best[key] = min(values) if key in LOWER_IS_BETTER else max(values)
    return best


def differing_settings(rows: list[dict[str, Any]]) -> dict[str, list[Any]]:
    """``{key.path: [each run's value]}`` for the settings that are not the same in every run whose
    settings are known (a run's missing key is None; a run with none known shows None throughout)."""
    known = [row["settings"] for row in rows if row["settings"] is not None]
    keys = list(dict.fromkeys(k for settings in known for k in settings))
    differ = {}
    for key in keys:
        values = [settings.get(key) for settings in known]
        if any(v != values[0] for v in values):
            differ[key] = [None if row["settings"] is None else row["settings"].get(key) for row in rows]
    return differ


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.4f}" if isinstance(value, float) else str(value)


def _setting(value: Any) -> str:
    return "-" if value is None else json.dumps(value) if isinstance(value, (list, dict)) else str(value)


def render(rows: list[dict[str, Any]], fmt: str = "terminal") -> str:
    best, differ = best_values(rows), differing_settings(rows)
    if fmt == "csv":
        return _csv(rows, differ)
    if fmt == "markdown":
        return _markdown(rows, best, differ)
    return _terminal(rows, best, differ)


def _csv(rows: list[dict[str, Any]], differ: dict[str, list[Any]]) -> str:
    """Full precision, one column per differing setting: it is read by programs, not people."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([key for key, _ in COLUMNS] + list(differ))
    for i, row in enumerate(rows):
        metrics = ["" if row[key] is None else row[key] for key, _ in COLUMNS]
        writer.writerow(metrics + ["" if values[i] is None else _setting(values[i]) for values in differ.values()])
    return buf.getvalue()


def _markdown(rows: list[dict[str, Any]], best: dict[str, float], differ: dict[str, list[Any]]) -> str:
    def cell(row, key):
        text = _cell(row[key])
        return f"**{text}**" if key in best and row[key] == best[key] else text

    labels = [label for _, label in COLUMNS]
    lines = ["| " + " | ".join(labels) + " |", "|" + "|".join("---" for _ in labels) + "|"]
    lines += ["| " + " | ".join(cell(row, key) for key, _ in COLUMNS) + " |" for row in rows]
    lines.append("| best | " + " | ".join(_cell(best.get(key)) for key, _ in COLUMNS[1:]) + " |")
    if differ:
        lines += ["", "| setting | " + " | ".join(row["run"] for row in rows) + " |",
                  "|" + "|".join("---" for _ in range(len(rows) + 1)) + "|"]
        lines += ["| " + " | ".join([key] + [_setting(v) for v in values]) + " |" for key, values in differ.items()]
    return "\n".join(lines) + "\n"


def _terminal(rows: list[dict[str, Any]], best: dict[str, float], differ: dict[str, list[Any]]) -> str:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    runs = [escape(row["run"]) for row in rows]
    # Runs as columns: a dozen metrics fit a terminal's height better than its width.
    table = Table("metric", *runs, "best")
    for key, label in COLUMNS[1:]:
        cells = [escape(_cell(row[key])) for row in rows]
        if key in best:
            cells = [f"[bold]{c}[/bold]" if row[key] == best[key] else c for c, row in zip(cells, rows)]
        table.add_row(label, *cells, _cell(best.get(key)) if key in best else "")
    console = Console(file=io.StringIO(), width=200, force_terminal=False)
    console.print(table)
    if differ:
        settings = Table("setting", *runs, title="settings that differ")
        for key, values in differ.items():
            settings.add_row(escape(key), *[escape(_setting(v)) for v in values])
        console.print(settings)
    elif all(row["settings"] is not None for row in rows):
        console.print("the runs' settings are all the same")
    return console.file.getvalue()
