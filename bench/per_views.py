"""Test IoU by number of views, side by side for several evaluated runs (their report.json's
``per_views``: the IoU with the first k of each sample's views, k = 1..V).

    python bench/per_views.py runs/lift runs/hull runs/pix2vox [--views 1,2,3,5,8] [--against runs/hull]

Prints a markdown table, one row per k, one column per run (named by its pipeline, and by its folder
too where two runs share a pipeline), and with ``--against`` each run's lead over that run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from recon.core import ReconError, read_json
from recon.core.bench.sweep import view_counts


def folder(path: Path) -> str:
    """The run folder's name, of a run folder or of its report.json."""
    return (path.parent if path.suffix == ".json" else path).name


def per_views(path: Path) -> tuple[str, dict[int, float]]:
    """A run's name and its IoU by number of views; a run without them raises ReconError saying why."""
    report = path / "report.json" if path.is_dir() else path
    try:
        data = read_json(report, what="a run's report.json",
                         missing=f"{path} has no report: evaluate the run first (`recon evaluate --run {path}`)")
        return data.get("pipeline", folder(path)), {int(k): float(v["iou"]) for k, v in data["per_views"].items()}
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ReconError(f"{report} is not a report of `recon evaluate`: {type(e).__name__} {e}") from e


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders or report.json files")
    parser.add_argument("--views", default=None, help="the view counts to show, e.g. 1,2,3,5,8 (default: all)")
    parser.add_argument("--against", type=Path, help="a run whose IoU each other run's is set against")
    args = parser.parse_args(argv)
    try:
        columns = [per_views(p) for p in args.runs]
        base = per_views(args.against)[1] if args.against else None
        counts = sorted(set().union(*(ious for _, ious in columns)))
        if args.views:
            counts = view_counts(args.views, max(counts))
    except ReconError as e:
        parser.error(str(e))  # exits 2
    names = [name for name, _ in columns]
    header = ["views"] + [f"{name} ({folder(path)})" if names.count(name) > 1 else name
                          for name, path in zip(names, args.runs)]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for k in counts:
        cells = []
        for _, ious in columns:
            if k not in ious:
                cells.append("-")
            elif base is not None and k in base:
                cells.append(f"{ious[k]:.3f} ({ious[k] - base[k]:+.3f})")
            else:
                cells.append(f"{ious[k]:.3f}")
        print(f"| {k} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
