"""Would a threshold per number of views beat the one chosen on val? For a run's checkpoint, the mean IoU
after its post-processing at each threshold of its ``eval.sweep``, with the first k of each sample's views,
on its val and test splits; the best threshold of each row is starred.

    python bench/thresholds_by_views.py RUN DATA [--views 1,2,3,5,8]

One pass a k and split, no turns (as a pipeline without ``eval.symmetries`` evaluates).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from recon.core import ReconError
from recon.core.bench.sweep import view_counts
from recon.core.evaluation.evaluate import sweep_ious
from recon.core.model.builder import build_postproc
from recon.core.run.checkpoint import load_model
from recon.core.run.datasets import open_split
from recon.core.run.device import inference_precision
from recon.core.run.loader import make_loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder (its checkpoints/best.pt)")
    parser.add_argument("data", type=Path, help="the run's dataset")
    parser.add_argument("--views", default=None, help="the view counts, e.g. 1,2,3,5,8 (default: 1 to all)")
    args = parser.parse_args()
    try:
        spec, model, _ = load_model(args.run / "checkpoints" / "best.pt")
        views = tuple(spec.data.views)
        counts = view_counts(args.views, len(views))
        chain = build_postproc(spec)
        precision = inference_precision(spec.eval.precision, torch.device("cpu"))
        sweep = list(spec.eval.sweep)
        print("| split | views | " + " | ".join(str(t) for t in sweep) + " |")
        print("|---|---|" + "---|" * len(sweep))
        for split in ("val", "test"):
            loader = make_loader(open_split(spec, args.data, split), spec.eval.batch_size, spec.data.num_workers)
            for k in counts:
                means = sweep_ious(model, loader, precision, chain, sweep, views=views[:k])
                best = max(means, key=means.get)
                cells = [f"{m:.4f}" + ("*" if t == best else "") for t, m in means.items()]
                print(f"| {split} | {k} | " + " | ".join(cells) + " |", flush=True)
    except ReconError as e:
        parser.error(str(e))  # exits 2


if __name__ == "__main__":
    main()
