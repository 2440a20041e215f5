"""A pipeline's training step against variants of it, alternated in one process on one batch.

    python bench/train_variants.py --pipeline recon_lift_cpu --threads 2 \
        --variant views 'model.fuser.params.fusion=[min,max,mean,pairs,views]'

Each variant is a name and ``--set`` overrides of the pipeline. Every model is built with random
weights and takes the trainer's step (in the variant's precision: its loss and the fuser's own
terms, backward, the optimizer's update) on the same random batch; the models take turns, in
rounds, and each figure is a median. Printed: each variant's step time and its ratio to the pipeline's.
"""

from __future__ import annotations

import argparse

import torch

from recon.core import build_model, load_pipeline
from recon.core.bench.model import alternate, print_step_times, random_init, random_target, random_views, training_step
from recon.core.data.rigs import example_cameras
from recon.core.run.device import autocast


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="recon_lift_cpu")
    parser.add_argument("--variant", nargs="+", action="append", required=True, metavar=("NAME", "KEY=VALUE"),
                        help="a name and the overrides that make the variant (repeatable)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, help="default: the pipeline's training batch")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    variants = {"pipeline": []} | {name: sets for name, *sets in args.variant}
    if len(variants) != len(args.variant) + 1:
        raise SystemExit("error: each variant needs its own name, other than 'pipeline'")
    steps, batch = {}, None
    for name, sets in variants.items():
        spec = random_init(load_pipeline(args.pipeline, sets))
        batch = args.batch or batch or spec.train.batch_size  # every variant on the pipeline's batch
        steps[name], _ = training_step(spec, build_model(spec), random_views(spec, batch), random_target(spec, batch),
                                       autocast=autocast(spec.train, torch.device("cpu")),
                                       cameras=example_cameras(spec.data, batch))
    times = alternate(steps, args.repeats, args.rounds)
    print_step_times(args.pipeline, batch, args.threads, args.rounds, times, "pipeline", "the pipeline's")


if __name__ == "__main__":
    main()
