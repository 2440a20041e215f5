"""``recon evaluate``: the standard metrics of a trained model on a split, with report.json and report.html."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config.data import HELDOUT_SETS
from ..contracts.errors import PipelineError
from ..evaluation.evaluate import evaluate_checkpoint
from ..run.device import INFERENCE_PRECISIONS
from ..run.run_folder import RunFolder
from .common import add_precision_arg, print_evaluation


def cmd_evaluate(args: argparse.Namespace) -> int:
    if (args.run is None) == (args.checkpoint is None):
        raise PipelineError("give exactly one of --run RUN or --checkpoint CKPT")
    if args.meshes is not None and args.split is not None:
        raise PipelineError("--meshes evaluates every mesh of the folder: --split does not apply; drop it")
    checkpoint = RunFolder.existing(args.run, need="best").best if args.run is not None else args.checkpoint
    written = evaluate_checkpoint(checkpoint, data=args.data, split=args.split, out=args.out,
                                  save_predictions=args.save_predictions, quiet=args.quiet, symmetries=args.symmetries,
                                  precision=args.precision, against_precision=args.against_precision,
                                  meshes=args.meshes, against_hull=args.against_hull)
    print_evaluation(written, args.quiet)
    return 0


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="the standard metrics of a trained model on a split, with report.json/html")
    p.add_argument("--run", type=Path, help="a run folder (its checkpoints/best.pt)")
    p.add_argument("--checkpoint", type=Path, help="a checkpoint file")
    p.add_argument("--data", type=Path, help="dataset folder; default: the one the model was trained on (with "
                   "--meshes: where their dataset is written; default: a folder of datasets/)")
    p.add_argument("--meshes", type=Path, metavar="DIR",
                   help="evaluate on a folder of meshes (in sub-folders named by kind), rendered through the "
                        "pipeline's rig and views: report-meshes-<DIR's name>.json/html (docs/meshes.md); default: "
                        "the dataset's split")
    p.add_argument("--split", metavar="NAME",
                   help=f"train, val or test (default: the pipeline's eval.split, test); or a fixed held-out set, "
                        f"{' or '.join(HELDOUT_SETS)}, generated with the pipeline's data settings and evaluated "
                        "whole: report-<NAME>.json/html (docs/generalisation.md)")
    p.add_argument("--against-hull", action="store_true",
                   help="also evaluate the visual hull of the true masks on the same samples, and set its IoU beside "
                        "the model's per kind in the report (hull)")
    p.add_argument("--out", type=Path, help="folder for the report; default: the run folder")
    p.add_argument("--save-predictions", action="store_true", help="also write predictions.npz")
    p.add_argument("--symmetries", action=argparse.BooleanOptionalAction, default=None,
                   help="average each prediction over the views' symmetries (eval.symmetries); default: as the "
                        "pipeline says")
    add_precision_arg(p)
    p.add_argument("--against-precision", choices=INFERENCE_PRECISIONS,
                   help="also evaluate the split in this precision and set the two side by side in report.json's "
                        "precision_check: IoU, the voxels that differ")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=cmd_evaluate)
