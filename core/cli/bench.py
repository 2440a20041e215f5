"""``recon bench``: where a pipeline's time goes, as ratios measured in one process."""

from __future__ import annotations

import argparse
import json

import torch

from ..bench.model import bench
from ..bench.sweep import AXES, parse_sweep, sweep
from ..bench.tables import print_sweep, print_table
from .common import add_precision_arg, add_set_arg


def run_bench(args: argparse.Namespace) -> int:
    sweeps = [parse_sweep(text) for text in args.sweep]  # all checked before any is timed
    if args.threads:
        # On a loaded machine fewer threads than cores can be many times faster: OpenMP's
        # barriers wait for every thread, and a descheduled one stalls them all.
        torch.set_num_threads(args.threads)
    if sweeps:
        results = [sweep(args.pipeline, args.overrides, s.axis, s.values, repeats=args.repeats,
                         precision=args.precision, device=args.device) for s in sweeps]
        if args.json:
            print(json.dumps(results if len(results) > 1 else results[0], indent=2))
        else:
            for result in results:
                print_sweep(result)
        return 0
    result = bench(args.pipeline, args.overrides, repeats=args.repeats, batch=args.batch, precision=args.precision,
                   train=not args.no_train, device=args.device, optimise=not args.eager, compile=args.compile,
                   data=not args.no_data, against=args.against, second=not args.no_second_precision)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="time a pipeline against its bare encoder and the machine's peak, in one process")
    p.add_argument("--pipeline", default="enhanced_pix2vox",
                   help="the pipeline to time: a name (see `recon plugins --pipelines`) or a YAML/JSON file")
    add_set_arg(p)
    p.add_argument("--repeats", type=int, default=7,
                   help="timed runs of each figure after a warm-up (training figures half as many); the median counts")
    p.add_argument("--batch", type=int, default=8, help="samples per batch")
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    p.add_argument("--threads", type=int, help="CPU threads (torch.set_num_threads); default: torch's")
    add_precision_arg(p, default="the pipeline's eval.precision; inference is also timed in a second precision, "
                                 "float32 beside a reduced one and the device's reduced one beside float32; training "
                                 "is timed in its own, train.amp")
    p.add_argument("--eager", action="store_true",
                   help="time inference on the model as trained, without the batch-norm folding and "
                        "channels-last layout that `recon reconstruct` applies")
    p.add_argument("--compile", action="store_true", help="torch.compile the model for inference")
    p.add_argument("--against", metavar="PIPELINE",
                   help="also time another pipeline's model on the same sample (e.g. pix2vox_a), prepared alike, "
                        "in float32 as published")
    p.add_argument("--sweep", action="append", default=[], metavar="AXIS=V1,V2,...",
                   help=f"instead of the other figures, one sample's time, peak memory and FLOPs at each value of "
                        f"AXIS ({', '.join(AXES)}), e.g. resolution=32,64,128 or views=1,2,3,5,8,12,24 "
                        "(repeatable)")
    p.add_argument("--no-second-precision", action="store_true",
                   help="time inference in --precision alone, without a second precision beside it (which takes "
                        "long where the device only emulates it)")
    p.add_argument("--no-train", action="store_true", help="skip the training-step figures")
    p.add_argument("--no-data", action="store_true", help="skip dataset generation and loader figures")
    p.add_argument("--json", action="store_true", help="print the figures as JSON instead of a table")
    p.set_defaults(func=run_bench)
