"""A copy of a run's best.pt whose batch-norm statistics are measured anew, as an even average over N batches
of its training split (augmented, and with as many views as training draws for each batch), with its threshold
chosen again on val: how much of a model's IoU at each number of views hangs on the running statistics of the
last batches it trained on (docs/experiments.md).

    python bench/recalibrate_bn.py RUN D N OUT
    recon evaluate --checkpoint OUT/checkpoints/best.pt --data D --out OUT
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import torch

from recon.core import ReconError
from recon.core.evaluation.evaluate import val_threshold
from recon.core.run.checkpoint import load_model
from recon.core.run.datasets import open_split
from recon.core.run.device import training_precision
from recon.core.run.files import write_atomically
from recon.core.run.loader import make_loader, seed_process
from recon.core.run.predict import forward


@torch.no_grad()
def recalibrate(model: torch.nn.Module, batches, count: int, precision) -> int:
    """Each batch norm's running mean and variance as the even average over ``count`` batches of
    ``batches`` (fewer where it has fewer); returns how many it took."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        raise ReconError("the model has no batch norm, so there are no statistics to measure anew")
    momenta = [norm.momentum for norm in norms]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # a cumulative average: every batch counts alike
    model.train()
    taken = 0
    for taken, batch in enumerate(itertools.islice(batches, count), start=1):
        forward(model, batch, precision)
    for norm, momentum in zip(norms, momenta):
        norm.momentum = momentum
    return taken


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder")
    parser.add_argument("data", type=Path, help="its dataset (the training split is read)")
    parser.add_argument("batches", type=int, help="training batches to average the statistics over (at least 1)")
    parser.add_argument("out", type=Path, help="where the copy goes, as OUT/checkpoints/best.pt (a new one)")
    args = parser.parse_args(argv)
    source, copy = args.run / "checkpoints" / "best.pt", args.out / "checkpoints" / "best.pt"
    if copy.exists():
        parser.error(f"{copy} exists: give a new OUT")
    if args.batches < 1:
        parser.error(f"batches must be at least 1, got {args.batches}")
    cpu = torch.device("cpu")
    try:
        spec, model, payload = load_model(source)
        # The augmentation of a loader without workers draws from these: the same call, the same statistics.
        seed_process(spec.train.seed)
        train = open_split(spec, args.data, "train", augment=True)
        loader = make_loader(train, spec.train.batch_size, spec.data.num_workers, seed=spec.train.seed,
                             shuffle=True, drop_last=len(train) >= spec.train.batch_size)
        taken = recalibrate(model, loader, args.batches, training_precision(spec.train, cpu))
        threshold, sweep = val_threshold(model.eval(), spec, args.data, cpu)
    except ReconError as e:
        parser.error(str(e))  # exits 2
    payload.update(model=model.state_dict(), threshold=threshold, threshold_source="val",
                   val_sweep={str(k): v for k, v in sweep.items()})
    copy.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(copy, lambda f: torch.save(payload, f))
    print(f"{copy}: {source}'s weights, batch-norm statistics over {taken} training batches, "
          f"threshold {threshold:g} (val IoU {sweep[threshold]:.4f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
