"""One table of the standard metrics across runs, read from their report.json files."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

from ..contracts.errors import DataError
from .report import STANDARD_METRICS

COLUMNS: tuple[tuple[str, str], ...] = (
    ("run", "run"), ("pipeline", "pipeline"), ("samples", "samples"), ("turns", "turns"), ("threshold", "threshold"),
    *STANDARD_METRICS,
    ("raw_iou", "IoU (raw)"), ("all_empty_iou", "IoU all-empty"), ("all_full_iou", "IoU all-full"),
)


def read_report(path: Path) -> dict[str, Any]:
    """The report of a run folder (its report.json) or a report file itself."""
    path = Path(path)
    file = path / "report.json" if path.is_dir() else path
    if not file.is_file():
        hint = f"; evaluate it first with `recon evaluate --run {path}`" if path.is_dir() else ""
        raise DataError(f"{file} does not exist{hint}")
    try:
        report = json.loads(file.read_text())
    except json.JSONDecodeError as e:
        raise DataError(f"{file} is not valid JSON: {e}") from e
    if not isinstance(report, dict) or "metrics" not in report:
        raise DataError(f"{file} is not a recon report (no 'metrics' object)")
    return report


def compare(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """One row per run: ``{column key: value}`` for the keys of :data:`COLUMNS`."""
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
        rows.append(row)
    return rows


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.4f}" if isinstance(value, float) else str(value)


def render(rows: list[dict[str, Any]], fmt: str = "terminal") -> str:
    labels = [label for _, label in COLUMNS]
    cells = [[_cell(row[key]) for key, _ in COLUMNS] for row in rows]
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow([key for key, _ in COLUMNS])
        # Full precision in CSV: it is read by programs, not people.
        writer.writerows([["" if row[key] is None else row[key] for key, _ in COLUMNS] for row in rows])
        return buf.getvalue()
    if fmt == "markdown":
        lines = ["| " + " | ".join(labels) + " |", "|" + "|".join("---" for _ in labels) + "|"]
        lines += ["| " + " | ".join(c) + " |" for c in cells]
        return "\n".join(lines) + "\n"
    from rich.console import Console
    from rich.table import Table

    # Runs as columns: a dozen metrics fit a terminal's height better than its width.
    table = Table("metric", *[row["run"] for row in rows])
    for i, label in enumerate(labels[1:], start=1):
        table.add_row(label, *[c[i] for c in cells])
    console = Console(file=io.StringIO(), width=200, force_terminal=False)
    console.print(table)
    return console.file.getvalue()
