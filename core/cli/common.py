"""What the subcommands share: the pipeline arguments, the consoles, the evaluation summary."""

from __future__ import annotations

import argparse

from rich.console import Console
from rich.markup import escape

console = Console()
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def add_pipeline_args(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """The pipeline argument and ``--set`` overrides, the same on every command that takes a pipeline."""
    kw = {} if required else {"nargs": "?"}
    parser.add_argument("pipeline", help="a pipeline name (see `recon plugins --pipelines`) or a YAML/JSON file", **kw)
    add_set_arg(parser)


def add_set_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override a pipeline field, e.g. --set train.epochs=3 (repeatable)",
    )


def print_evaluation(written, quiet: bool) -> None:
    """The headline figures of an evaluation report, and where it was written."""
    if quiet:
        return
    r = written.report
    m, raw, trivial = r["metrics"], r["raw"], r["trivial"]
    err_console.print(
        f"{r['split']} IoU {m['iou']:.4f} (raw {raw['iou']:.4f}) at threshold {r['threshold']:.3g} "
        f"on {r['samples']} samples; "
        f"all-empty predictor {trivial['all_empty']['iou']:.4f}, all-full predictor {trivial['all_full']['iou']:.4f}\n"
        f"voxel accuracy {m['voxel_accuracy']:.4f}, F-Score@1% {m['fscore_1pct']:.4f}, "
        f"Chamfer L1 {m['chamfer_l1']:.4f} (unit cube)\n"
        f"report: {written.json} and {written.html}"
        + (f"; predictions: {written.predictions}" if written.predictions else ""),
        markup=False,
    )
    for warning in r.get("warnings", []):
        err_console.print(f"[bold yellow]warning:[/bold yellow] {escape(warning)}")
