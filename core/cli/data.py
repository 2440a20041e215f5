"""The ``recon data`` command: generate, check and show datasets."""

from __future__ import annotations

import argparse
from pathlib import Path

from pydantic import ValidationError
from rich.markup import escape
from rich.table import Table

from ..config.data import APPEARANCES, KIND_MIXES, KNOWN_KINDS, DataSpec, RigSpec
from ..contracts.errors import DataError, PipelineError
from ..contracts.geometry import VIEW_NAMES
from .common import add_set_arg, console

# The flags that set one field of the data section each: (flag, field).
SETTING_FLAGS = (
    ("--samples", "samples"), ("--seed", "seed"), ("--resolution", "resolution"), ("--image-size", "image_size"),
    ("--views", "views"), ("--kinds", "kinds"), ("--pose", "pose"), ("--points", "points"),
    ("--voxelizer", "voxelizer"), ("--split", "split"), ("--rig", "rig"), ("--appearance", "appearance"),
)
# What a dataset of meshes takes from elsewhere: one sample per file, voxelized by its own rule.
NOT_FOR_MESHES = ("samples", "kinds", "voxelizer")


def _flag_settings(args: argparse.Namespace) -> dict:
    given = {field: getattr(args, field) for _, field in SETTING_FLAGS if getattr(args, field) is not None}
    if "split" in given:
        given["split"] = dict(zip(("train", "val", "test"), given["split"]))
    if "rig" in given:
        given.update(_rig_settings(given["rig"], "views" in given))
    return given


def _rig_settings(words: list[str], views_given: bool) -> dict:
    """``--rig TYPE [N]`` as the data section's ``rig`` and, unless ``--views`` names them, all of its views."""
    if len(words) > 2 or (len(words) == 2 and not words[1].isdigit()):
        raise PipelineError(f"--rig {' '.join(words)}: expected a rig and at most a number of views: orthographic5, "
                            "r2n2 [N] or sphere N")
    rig = {"type": words[0], **({"views": int(words[1])} if len(words) == 2 else {})}
    try:
        names = RigSpec.model_validate(rig).view_names()
    except ValidationError:
        return {"rig": rig}  # resolve_spec says what is wrong with it, as with any setting
    return {"rig": rig, **({"views": list(names)} if names and not views_given else {})}


def _pipeline_spec(args: argparse.Namespace, given: dict):
    """The pipeline of ``--pipeline`` (with ``--set``), refused beside flags that would change its data."""
    from ..config.loader import load_pipeline

    if given:
        flags = [flag for flag, field in SETTING_FLAGS if field in given]
        raise PipelineError(
            f"--pipeline takes the dataset's settings from the pipeline's data section, so {', '.join(flags)} "
            f"would make another dataset than it expects; drop them, or give them as --set "
            f"data.{next(iter(given))}=VALUE (and the same --set to `recon run`)"
        )
    return load_pipeline(args.pipeline, args.overrides)


def _pipeline_data(args: argparse.Namespace, given: dict) -> tuple[DataSpec, Path]:
    """The data section of ``--pipeline`` (with ``--set``), and where ``recon run`` looks for its dataset."""
    from ..run.datasets import dataset_root

    spec = _pipeline_spec(args, given)
    if spec.data.source.type != "synthetic":
        raise PipelineError(
            f"{args.pipeline}: data.source is {spec.data.source.type!r}, whose data recon does not generate; "
            "`recon data generate --pipeline` makes the datasets of pipelines with data.source.type synthetic"
        )
    return spec.data, dataset_root(spec)


def _generate(args: argparse.Namespace) -> int:
    from ..data.generator import generate_dataset, resolve_spec

    given = _flag_settings(args)
    if args.meshes is not None:
        return _generate_meshes(args, given)
    if args.pipeline:
        data, default_root = _pipeline_data(args, given)
    elif args.overrides:
        raise PipelineError("--set changes a pipeline's data section: give the pipeline with --pipeline P")
    elif args.out is None:
        raise PipelineError("--out DIR is needed (or --pipeline P, to generate where `recon run --pipeline P` reads)")
    else:
        data, default_root = resolve_spec(None, given), None
    root = generate_dataset(args.out or default_root, data, workers=args.workers, progress=True,
                            overwrite=args.overwrite)
    console.print(f"dataset in [bold]{escape(str(root))}[/bold]")
    if args.pipeline:
        data_arg = "" if args.out is None else f" --data {root}"
        console.print(f"`recon run --pipeline {args.pipeline}{data_arg}` reads it", highlight=False, markup=False)
    return 0


def _generate_meshes(args: argparse.Namespace, given: dict) -> int:
    from ..data.generator import resolve_spec
    from ..data.mesh_dataset import generate_mesh_dataset

    unused = [flag for flag, field in SETTING_FLAGS if field in given and field in NOT_FOR_MESHES]
    if unused:
        raise PipelineError(f"--meshes makes one sample of each mesh file, voxelized by its own rule (docs/meshes.md), "
                            f"so {', '.join(unused)} do(es) not apply; drop them")
    if args.out is None:
        raise PipelineError("--meshes needs --out DIR: the folder to write the dataset into")
    if args.pipeline:
        data = _pipeline_spec(args, given).data
    elif args.overrides:
        raise PipelineError("--set changes a pipeline's data section: give the pipeline with --pipeline P")
    else:
        data = resolve_spec(None, given)
    root = generate_mesh_dataset(args.out, args.meshes, data, workers=args.workers, progress=True,
                                 overwrite=args.overwrite)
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
    console.print(f"wrote [bold]{escape(str(out))}[/bold] (open it in a browser)")
    return 0


def register(subparsers) -> None:
    data = subparsers.add_parser("data", help="generate, check and show multi-view datasets")
    sub = data.add_subparsers(dest="data_command", required=True, metavar="{generate,check,show}")
    defaults = DataSpec()

    p = sub.add_parser(
        "generate", help="generate (or complete) the synthetic dataset, or one of your meshes (--meshes)",
        description="Generate the synthetic dataset into --out, or complete one cut short; with --meshes DIR, "
                    "the dataset of the meshes under DIR instead (docs/meshes.md). A folder holding "
                    "anything but recon's own dataset of the same settings is refused; --overwrite replaces a "
                    "recon dataset of other settings, deleting only the files recon wrote.",
    )
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="dataset folder (with --pipeline, default: where `recon run --pipeline P` reads its data)")
    p.add_argument("--pipeline", metavar="P",
                   help="make exactly the dataset pipeline P expects (its data section), instead of the flags below")
    add_set_arg(p)
    p.add_argument("--overwrite", action="store_true",
                   help="replace a recon dataset of other settings in --out (only the files recon wrote are deleted)")
    p.add_argument("--meshes", type=Path, metavar="DIR",
                   help="a folder of meshes (.obj, .ply, .stl, .off, .glb, .gltf) in sub-folders named by kind: "
                        "one sample of each, rendered through the rig (needs --out; default: the synthetic shapes)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes generating at once (default: one per CPU core; 0: in this process)")
    settings = p.add_argument_group("the dataset's settings (without --pipeline)")
    settings.add_argument("--samples", type=int, metavar="N",
                          help=f"number of samples (default: {defaults.samples})")
    settings.add_argument("--seed", type=int, metavar="S",
                          help=f"sample i depends only on (seed, i) (default: {defaults.seed})")
    settings.add_argument("--resolution", type=int, metavar="R",
                          help=f"voxel grid side: 16, 32, 64 or 128 (default: {defaults.resolution})")
    settings.add_argument("--image-size", type=int, metavar="PX",
                          help=f"view side in pixels (default: {defaults.image_size})")
    settings.add_argument("--views", nargs="+", metavar="VIEW",
                          help=f"the views rendered, a subset of: {', '.join(VIEW_NAMES)} (default: all)")
    settings.add_argument("--kinds", nargs="+", metavar="KIND",
                          help=f"shape kinds, any of: {', '.join(KNOWN_KINDS)}; or {', '.join(KIND_MIXES)} (all the "
                               "procedural families; all but the held-out ones, docs/shapes.md) (default: the eight of "
                               "the paper's set)")
    settings.add_argument("--appearance", choices=APPEARANCES + ("mix",),
                          help="how the views are drawn (docs/shapes.md, appearances); mix: one of shaded, flat, "
                               f"textured, studio per sample (default: {defaults.appearance})")
    settings.add_argument("--pose", choices=("none", "yaw", "any"),
                          help=f"none: upright; yaw: turned about z; any: any rotation (default: {defaults.pose})")
    settings.add_argument("--points", type=int, metavar="N",
                          help=f"surface points per sample (default: {defaults.points})")
    settings.add_argument("--voxelizer", choices=("exact", "paper"),
                          help="exact: a voxel is occupied when its centre is inside the shape; paper: the seed "
                               f"paper's surface points, filled and smoothed (default: {defaults.voxelizer})")
    settings.add_argument("--rig", nargs="+", metavar=("TYPE", "N"),
                          help="the cameras: orthographic5 (the five views, the default), r2n2 [N] (N perspective "
                               "views drawn as 3D-R2N2's, 24 by default) or sphere N (N views around the cube)")
    settings.add_argument("--split", nargs=3, type=float, metavar=("TRAIN", "VAL", "TEST"),
                          help="shares of the train, val and test splits (default: "
                               f"{defaults.split.train} {defaults.split.val} {defaults.split.test})")
    p.set_defaults(func=_generate)

    p = sub.add_parser("check", help="validate a dataset folder and list what is wrong (exit 1 if anything is)")
    p.add_argument("dir", type=Path, help="the dataset folder (manifest.json, samples/<id>/)")
    p.set_defaults(func=_check)

    p = sub.add_parser("show", help="write an HTML page of one sample (views, masks, voxels in 3D)")
    p.add_argument("dir", type=Path, help="the dataset folder")
    p.add_argument("id", help="sample id, e.g. 000012 or 12")
    p.add_argument("--out", type=Path, default=None,
                   help="the page to write (default: a new file in the system's temporary folder, never the dataset)")
    p.set_defaults(func=_show)
