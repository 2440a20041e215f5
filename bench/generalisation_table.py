"""The table of issue 32's benchmark from reports written with ``recon evaluate --against-hull``: per
report and per kind, the model's IoU beside the hull's and the lead, and the lowest lead of each report.

    python bench/generalisation_table.py REPORT.json [REPORT.json ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def refuse(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def rows(path: Path) -> list[tuple[str, str, float, float]]:
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        refuse(f"{path} is not a report: {e}")
    if "hull" not in report:
        refuse(f"{path} has no hull beside the model: evaluate with --against-hull")
    name = path.parent.name
    hull = report["hull"]
    out = [(name, "all", report["metrics"]["iou"], hull["iou"])]
    return out + [(name, kind, k["model"], k["hull"]) for kind, k in sorted(hull["per_kind"].items())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("reports", nargs="+", type=Path)
    args = parser.parse_args()
    print("| set | kind | model | hull | lead |\n|---|---|---|---|---|")
    for path in args.reports:
        table = rows(path)
        for name, kind, model, hull in table:
            print(f"| {name} | {kind} | {model:.3f} | {hull:.3f} | {model - hull:+.3f} |")
        lowest = min(table[1:], key=lambda r: r[2] - r[3])
        print(f"| {table[0][0]} | lowest lead: {lowest[1]} | | | {lowest[2] - lowest[3]:+.3f} |")


if __name__ == "__main__":
    main()
