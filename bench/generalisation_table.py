"""The table of issue 32's benchmark from reports written with ``recon evaluate --against-hull``: per
report and per kind, the model's IoU beside the hull's and the lead, and the lowest lead of each report.

    python bench/generalisation_table.py REPORT.json [REPORT.json ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from recon.core import ReconError, read_json


def rows(path: Path) -> list[tuple[str, str, float, float]]:
    """A report's whole-set row and per-kind rows (set, kind, model, hull); raises ReconError saying
    what the file lacks."""
    report = read_json(path, what="a report of `recon evaluate --against-hull`")
    if "hull" not in report:
        raise ReconError(f"{path} has no hull beside the model: evaluate with --against-hull")
    name, hull = path.parent.name, report["hull"]
    try:
        # A dataset without kinds (a user's folder) has no per-kind rows: its report gives the whole set only.
        return [(name, "all", float(report["metrics"]["iou"]), float(hull["iou"]))] + [
            (name, kind, float(k["model"]), float(k["hull"])) for kind, k in sorted(hull.get("per_kind", {}).items())
        ]
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ReconError(f"{path} is not a report of `recon evaluate --against-hull`: {type(e).__name__} {e}") from e


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="+", type=Path)
    args = parser.parse_args()
    print("| set | kind | model | hull | lead |\n|---|---|---|---|---|")
    for path in args.reports:
        try:
            table = rows(path)
        except ReconError as e:
            parser.error(str(e))  # exits 2
        for name, kind, model, hull in table:
            print(f"| {name} | {kind} | {model:.3f} | {hull:.3f} | {model - hull:+.3f} |")
        if len(table) > 1:
            lowest = min(table[1:], key=lambda r: r[2] - r[3])
            print(f"| {table[0][0]} | lowest lead: {lowest[1]} | | | {lowest[2] - lowest[3]:+.3f} |")


if __name__ == "__main__":
    main()
