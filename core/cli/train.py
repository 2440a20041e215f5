"""``recon run`` and ``recon train``: a pipeline trained into a run folder (and, for run, evaluated)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..contracts.errors import PipelineError, ReconError
from .common import add_pipeline_args, print_evaluation
from .common import err_console as console


def _training_args(p: argparse.ArgumentParser) -> None:
    add_pipeline_args(p, required=False)
    p.add_argument("--pipeline", dest="pipeline_option", metavar="PIPELINE", help="the same as the positional PIPELINE")
    p.add_argument("--data", type=Path, help="dataset folder (generated there when absent); default datasets/<hash>")
    p.add_argument("--out", type=Path, help="run folder to create; default runs/<pipeline>-<date>-<time>")
    p.add_argument("--resume", type=Path, metavar="RUN", help="continue the run in RUN from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.add_argument("--nproc", type=int, default=1, metavar="N",
                   help="train in N processes on this machine (torch DDP through torchrun; one per GPU); "
                        "train.batch_size is per process")


def _pipeline(args: argparse.Namespace):
    """The pipeline of a fresh run, its stages checked (`_check_stages`), or None for --resume."""
    from ..config.loader import load_pipeline

    pipeline = args.pipeline_option or args.pipeline
    if args.resume is not None:
        if pipeline or args.overrides or args.out:
            raise PipelineError("--resume RUN continues RUN with the pipeline stored in it; "
                                "leave out the pipeline, --set and --out")
        return None
    if not pipeline:
        raise PipelineError("name a pipeline, e.g. `recon run --pipeline enhanced_pix2vox_cpu` "
                            "(see `recon plugins --pipelines`), or --resume RUN")
    spec = load_pipeline(pipeline, args.overrides)
    _check_stages(spec)
    return spec


def _check_stages(spec) -> None:
    """Each stage built once on the meta device (no memory, no weights), so that one refusing its
    parameters, or a ``train.init`` checkpoint that does not fit the model, does so before a dataset
    is generated for the run, not minutes after."""
    import torch

    from ..model.builder import build_loss, build_model, build_postproc
    from ..run.checkpoint import fitting_weights, without_pretrained

    build_loss(spec)
    build_postproc(spec)
    try:
        with torch.device("meta"):
            model = build_model(without_pretrained(spec))
        if spec.train.init is not None:
            fitting_weights(spec.train.init, model, "train.init")
    except ReconError:
        raise
    except Exception:  # noqa: BLE001 - a stage that needs real tensors to build is built, and checked, for training
        pass


def _dataset(spec, args: argparse.Namespace) -> Path:
    from ..engine import distributed
    from ..run.datasets import dataset_root, ensure_dataset

    root = dataset_root(spec, args.data)
    return distributed.main_first(lambda: ensure_dataset(spec, root, progress=not args.quiet),
                                  distributed.setup(spec.train.device))


def _trainer(args: argparse.Namespace):
    from ..engine.train import resume, start

    spec = _pipeline(args)
    if spec is None:
        return resume(args.resume, args.data, quiet=args.quiet)
    return start(spec, _dataset(spec, args), args.out, quiet=args.quiet)


def _launch(args: argparse.Namespace) -> int:
    """``--nproc N``: this command again in N processes under torchrun, the dataset made first
    (here, once) so no process waits on it."""
    from ..engine import distributed

    if args.nproc < 1:
        raise PipelineError(f"--nproc must be 1 or more (got {args.nproc})")
    if distributed.under_launcher():
        raise PipelineError("--nproc starts the processes itself; under torchrun leave it out")
    spec = _pipeline(args)
    argv = (["--debug"] if args.debug else []) + [args.command]
    if spec is not None:
        argv += [args.pipeline_option or args.pipeline, *(a for s in args.overrides for a in ("--set", s))]
        argv += ["--data", str(_dataset(spec, args))]
    elif args.data is not None:
        argv += ["--data", str(args.data)]
    for flag, value in (("--out", args.out), ("--resume", args.resume)):
        if value is not None:
            argv += [flag, str(value)]
    argv += [
        flag
        for flag, on in (("--quiet", args.quiet), ("--save-predictions", getattr(args, "save_predictions", False)))
        if on
    ]
    return distributed.launch(args.nproc, argv)


def _train(args: argparse.Namespace):
    from ..engine import distributed

    trainer = _trainer(args)
    d = trainer.display
    where = f"{trainer.dist.world} processes ({trainer.device.type})" if trainer.dist.active else trainer.device
    spread = trainer.spec.data.val_views
    taking = "" if spread is None else f" (taking {spread[0]} to {spread[1]} views, in equal shares)"
    d.print(
        f"training '{trainer.spec.name}' on {where}: {len(trainer.train_set)} train, "
        f"{len(trainer.val_set)} val samples{taking} from {trainer.data_root}; run folder {trainer.run.root}"
    )
    try:
        result = trainer.fit()
    finally:
        distributed.shutdown()
    d.print(result.summary())
    return trainer, result


def cmd_train(args: argparse.Namespace) -> int:
    if args.nproc != 1:
        return _launch(args)
    _train(args)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from ..evaluation.evaluate import evaluate_checkpoint

    if args.nproc != 1:
        return _launch(args)
    start = time.perf_counter()
    trainer, result = _train(args)
    if not trainer.dist.is_main:  # rank 0 evaluates; the others are done
        return 0
    written = evaluate_checkpoint(
        result.run.best, data=trainer.data_root, save_predictions=args.save_predictions, quiet=args.quiet
    )
    print_evaluation(written, args.quiet)
    if not args.quiet:
        console.print(f"done in {time.perf_counter() - start:.0f} s")
    return 0


def register(sub) -> None:
    p = sub.add_parser("run", help="the whole job: data (when absent), training, evaluation, report")
    _training_args(p)
    p.add_argument("--save-predictions", action="store_true", help="also write predictions.npz")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("train", help="train a pipeline into a run folder (or --resume one)")
    _training_args(p)
    p.set_defaults(func=cmd_train)
