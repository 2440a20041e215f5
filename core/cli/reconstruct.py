"""``recon reconstruct``: a user's images of the views to voxels, meshes and a page (:mod:`recon.core.reconstruct`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..contracts.errors import DataError
from ..reconstruct.export import (
    FORMATS,
    OutputFolderError,
    check_output_folder,
    check_outputs_replaceable,
    parse_formats,
    write_outputs,
)
from ..reconstruct.pipeline import (
    ReconstructionPipeline,
    check_threshold,
    samples_in,
    views_from_files,
    views_with_cameras,
)
from ..run.device import pick_device
from .common import add_precision_arg, console

INDEX_FILE = "index.json"  # batch mode's list of the samples and their folders


def _describe(rec, out: Path, files) -> None:
    console.print(
        f"[bold]{escape(rec.name)}[/bold]: {int(rec.occupancy.sum())} of {rec.occupancy.size} voxels "
        f"occupied at p >= {rec.threshold:g} -> {escape(str(out))}"
    )
    for view in rec.views:
        weight = "" if rec.weights is None else f"weight {rec.weights[view]:.3f}  "
        notes = "; ".join(rec.images[view].notes) or "used as given"
        console.print(
            f"  {view:<6} <- {escape(rec.images[view].where)}  {weight}[dim]{escape(notes)}[/dim]",
            highlight=False, soft_wrap=True,  # a path broken over two lines could not be copied
        )
    if rec.ignored:
        console.print(
            f"  [yellow]ignored view(s) {', '.join(rec.ignored)}: the model's fuser takes only "
            "the views it was trained on[/yellow]"
        )
    console.print(f"  [dim]wrote {', '.join(files)}[/dim]", highlight=False)


def _check_replaceable(out: Path, names: list[str]) -> None:
    """Nothing of the user's in ``out`` would be overwritten: checked before the model runs."""
    if len(names) == 1:
        check_outputs_replaceable(out)
        return
    for name in names:
        check_outputs_replaceable(out / name)
    try:
        index = json.loads((out / INDEX_FILE).read_text())
    except FileNotFoundError:
        return
    except (OSError, ValueError):
        index = None
    if not (isinstance(index, dict) and all(isinstance(v, dict) and "folder" in v for v in index.values())):
        raise OutputFolderError(f"{out / INDEX_FILE} is not an index recon wrote, and batch mode would replace it; "
                                "choose another --out")


def _reconstruct(args: argparse.Namespace) -> int:
    formats = parse_formats(args.format)
    check_output_folder(args.out)
    if args.threshold is not None:
        check_threshold(args.threshold, "--threshold")
    cameras = None
    if args.cameras is not None:
        if not args.views:
            raise DataError("--cameras gives the cameras of the images of --views; name the images with --views")
        views, cameras = views_with_cameras(args.views, args.cameras)
        samples = [("sample", views)]
    else:
        samples = [("sample", views_from_files(args.views))] if args.views else samples_in(args.views_dir)
    _check_replaceable(args.out, [name for name, _ in samples])
    pipe = ReconstructionPipeline.from_checkpoint(
        args.checkpoint, threshold=args.threshold, aspect=args.aspect, device=pick_device(args.device),
        precision=args.precision,
    )
    console.print(
        f"[dim]model from {escape(str(args.checkpoint))}: views {', '.join(pipe.trained_views)}, "
        f"{pipe.image_size} px, {pipe.model.resolution}^3, postproc {pipe.postproc!r}, "
        f"threshold {pipe.threshold:g} ({pipe.threshold_source}), in {escape(pipe.precision.describe())}[/dim]",
        highlight=False,
    )
    if cameras is not None:
        rec = pipe.reconstruct(samples[0][1], "sample", cameras=cameras)
        _describe(rec, args.out, write_outputs(rec, args.out, formats, mesh=args.mesh))
        return 0
    single = len(samples) == 1
    columns = (TextColumn("reconstructing"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    index = {}
    with Progress(*columns, console=console, disable=single) as progress:
        task = progress.add_task("reconstruct", total=len(samples))
        for rec in pipe.reconstruct_many(samples, args.batch_size, on_batch=lambda n: progress.advance(task, n)):
            out = args.out if single else args.out / rec.name
            files = write_outputs(rec, out, formats, mesh=args.mesh)
            index[rec.name] = {"folder": str(out), "fusion_weights": rec.weights}
            if single or args.verbose:
                _describe(rec, out, files)
    if not single:
        (args.out / INDEX_FILE).write_text(json.dumps(index, indent=2) + "\n")
        console.print(f"{len(samples)} samples reconstructed into {escape(str(args.out))} (index.json lists them)")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("reconstruct", help="reconstruct a voxel grid from your own images of the views")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT",
                   help="a checkpoint written by `recon train` (runs/<run>/checkpoints/best.pt)")
    p.add_argument("--cameras", type=Path, metavar="JSON", help="each image's camera, by its file name or stem "
                   "(docs/cameras.md), for a model whose fuser reads cameras: then any views, at any pose; "
                   "default: none, the views are the conventions' five, named by file")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--views",
        nargs="+",
        metavar="IMAGE",
        help="images named by view (front.png, left.jpg, ...), or all views in the model's order with none "
             "named by view; the output says which file became which view",
    )
    src.add_argument(
        "--views-dir",
        type=Path,
        metavar="DIR",
        help="a folder of view images, of sample folders, or a dataset (samples/<id>/)",
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="output folder, made when missing (one subfolder per sample in batch mode)")
    p.add_argument("--format", default=",".join(FORMATS),
                   help=f"the outputs to write, comma-separated: {', '.join(FORMATS)}, or all")
    p.add_argument("--threshold", type=float, metavar="T",
                   help="binarise at p >= T, a number in (0, 1) (default: the checkpoint's declared threshold)")
    p.add_argument("--mesh", choices=["blocky", "smooth"], default="blocky",
                   help="blocky: the exposed voxel faces; smooth: marching cubes")
    p.add_argument("--aspect", choices=["pad", "crop"], default="pad",
                   help="non-square images: pad: padded on their border colour; crop: centre-cropped")
    p.add_argument("--batch-size", type=int, default=8, metavar="N", help="samples per forward pass in batch mode")
    p.add_argument("--device", default="cpu", help="where the model runs: cpu, auto, cuda or cuda:N")
    add_precision_arg(p)
    p.add_argument("-v", "--verbose", action="store_true", help="describe every sample in batch mode, not only one")
    p.set_defaults(func=_reconstruct)
