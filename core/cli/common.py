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


def add_precision_arg(parser: argparse.ArgumentParser, default: str = "the pipeline's eval.precision") -> None:
    """``--precision``: what inference computes in, the same on every command that runs a model."""
    from ..run.device import INFERENCE_PRECISIONS

    parser.add_argument(
        "--precision", choices=INFERENCE_PRECISIONS, default=None,
        help="what the model computes in: auto is bfloat16 on a CPU that computes it natively (else float32) and "
             f"bfloat16 or float16 on CUDA; checkpoints stay float32 (default: {default})",
    )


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
        f"in {r['precision']['precision']} ({_precision_reason(r['precision'])})\n"
        f"report: {written.json} and {written.html}"
        + (f"; predictions: {written.predictions}" if written.predictions else ""),
        markup=False,
    )
    if "precision_check" in r:
        print_precision_check(r["precision_check"])
    if "hull" in r:
        hull = r["hull"]
        kinds = ", ".join(f"{k} {v['model']:.3f}/{v['hull']:.3f}" for k, v in hull["per_kind"].items())
        err_console.print(f"visual hull of the true masks: IoU {hull['iou']:.4f} (the model's lead "
                          f"{hull['lead']:+.4f}); per kind, model/hull: {kinds}", markup=False)
    for warning in r.get("warnings", []):
        err_console.print(f"[bold yellow]warning:[/bold yellow] {escape(warning)}")


def _precision_reason(record: dict) -> str:
    return f"eval.precision {record['asked']}" + (f": {record['why']}" if record["why"] else "")


def print_precision_check(check: dict) -> None:
    """The split in two precisions side by side (``recon evaluate --against-precision``)."""
    (a, first), (b, second) = check["precisions"].items()
    err_console.print(
        f"{check['split']} split in {a} and {b}: IoU {first['iou']:.4f} and {second['iou']:.4f} "
        f"(difference {check['iou_difference']:+.4f}; raw {first['raw_iou']:.4f} and {second['raw_iou']:.4f}); "
        f"{check['voxels_differ']} of {check['voxels']} voxels differ ({check['voxels_differ_fraction']:.2e}) in "
        f"{check['samples_differ']} of {check['samples']} samples; largest change of a probability "
        f"{check['max_probability_difference']:.2e}; the model took {first['model_seconds']:.2f} s and "
        f"{second['model_seconds']:.2f} s over the split",
        markup=False,
    )
