"""The ``recon data`` command: generate, check and show datasets."""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.markup import escape
from rich.table import Table

from ..config.data import SHAPE_KINDS
from ..contracts.errors import DataError
from .common import console


def _generate(args: argparse.Namespace) -> int:
    from ..data.generator import generate_dataset

    overrides = {"samples": args.samples, "seed": args.seed, "resolution": args.resolution,
                 "image_size": args.image_size, "pose": args.pose, "voxelizer": args.voxelizer}
    if args.kinds:
        overrides["kinds"] = args.kinds
    root = generate_dataset(args.out, workers=args.workers, progress=True, **overrides)
    console.print(f"dataset in [bold]{escape(str(root))}[/bold]")
    return 0


def _check(args: argparse.Namespace) -> int:
    from ..data.check import check_dataset

    problems = check_dataset(args.dir)
    if not problems:
        console.print(f"[green]{escape(str(args.dir))}: no problems found[/green]")
        return 0
    table = Table("sample", "file", "problem", title=f"{len(problems)} problem(s) in {escape(str(args.dir))}")
    for p in problems:
        table.add_row(p.sample or "-", p.file or "-", escape(p.message))
    console.print(table)
    return 1


def _show(args: argparse.Namespace) -> int:
    from ..evaluation.sample_page import show_sample

    sid = args.id.zfill(6) if args.id.isdigit() else args.id
    if not (Path(args.dir) / "samples" / sid).is_dir():
        raise DataError(f"{args.dir}: there is no sample {sid} (no folder samples/{sid}/)")
    out = show_sample(args.dir, sid, args.out)
    console.print(f"wrote [bold]{escape(str(out))}[/bold]")
    return 0


def register(subparsers) -> None:
    data = subparsers.add_parser("data", help="generate, check and show multi-view datasets")
    sub = data.add_subparsers(dest="data_command", required=True, metavar="{generate,check,show}")

    p = sub.add_parser("generate", help="generate (or complete) the synthetic dataset")
    p.add_argument("--out", required=True, type=Path, help="dataset folder")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resolution", type=int, default=64, help="voxel grid side: 16, 32, 64 or 128")
    p.add_argument("--image-size", type=int, default=224, help="view side in pixels")
    p.add_argument("--workers", type=int, default=None, help="processes (default: one per CPU core)")
    p.add_argument("--kinds", nargs="+", metavar="KIND", help=f"a subset of: {', '.join(SHAPE_KINDS)}")
    p.add_argument("--pose", choices=("none", "yaw", "any"), default="any")
    p.add_argument("--voxelizer", choices=("exact", "paper"), default="exact")
    p.set_defaults(func=_generate)

    p = sub.add_parser("check", help="validate a dataset folder and list what is wrong")
    p.add_argument("dir", type=Path)
    p.set_defaults(func=_check)

    p = sub.add_parser("show", help="write an HTML page of one sample")
    p.add_argument("dir", type=Path)
    p.add_argument("id", help="sample id, e.g. 000012 or 12")
    p.add_argument("--out", type=Path, default=None, help="the page (default: DIR/show-ID.html)")
    p.set_defaults(func=_show)
