"""The trainer's two CPU layout measures against a training step without them, in one process.

    python bench/layouts.py --pipeline recon_lift_cpu --threads 2

``fast_layout`` lays the Conv3d weights out channels-last, so their outputs are channels-last; it
also has each BatchNorm3d normalise a contiguous copy in training ("bn copies"), and the 3D U-Net's
upsampling hands its backward a contiguous gradient, not a slice of the concatenation's
("upsampling grad"). Each variant turns one or both off on the same model, weights and batch;
the variants take turns, in rounds, and each figure is a median.
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F
from torch import nn

import recon.plugins.decoders.unet3d as unet3d
from recon.core import build_model, load_pipeline
from recon.core.bench.model import alternate, print_step_times, random_init, random_target, random_views, training_step
from recon.core.run.device import autocast
from recon.core.run.host_memory import keep_freed_memory

UPSAMPLED = unet3d.upsampled


def _plain_upsampled(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2, mode="trilinear")


def _without_bn_copies(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, nn.BatchNorm3d):  # the only hooks fast_layout registers
            module._forward_pre_hooks.clear()
            module._forward_hooks.clear()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default="recon_lift_cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch", type=int, help="default: the pipeline's training batch")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the recon command, and so the trainer, has it
    spec = random_init(load_pipeline(args.pipeline))
    batch = args.batch or spec.train.batch_size
    images, target = random_views(spec, batch), random_target(spec, batch)
    variants = {
        "both": (True, True),
        "no bn copies": (False, True),
        "no upsampling grad": (True, False),
        "neither": (False, False),
    }
    steps = {}
    for name, (bn_copies, upsampling_grad) in variants.items():
        torch.manual_seed(0)
        model = build_model(spec)
        step, _ = training_step(spec, model, images, target, autocast=autocast(spec.train, torch.device("cpu")))
        if not bn_copies:
            _without_bn_copies(model)

        def run(step=step, upsampled=UPSAMPLED if upsampling_grad else _plain_upsampled):
            unet3d.upsampled = upsampled
            step()

        steps[name] = run
    times = alternate(steps, args.repeats, args.rounds)
    unet3d.upsampled = UPSAMPLED
    print_step_times(args.pipeline, batch, args.threads, args.rounds, times, "neither", "the step without either")


if __name__ == "__main__":
    main()
