"""Where a model's wrong voxels lie: on the object's surface or deeper, beside the hull of the true masks.

    python bench/error_shells.py RUN DATASET [--views 1,3,8] [--threads N]

For each number of views k (the first k of the pipeline's views, as evaluation by number of views takes
them), over the dataset's test split: the model's false positives by their chessboard distance from the
object (1: touching it, 2, 3, more) and its false negatives by their distance from the outside (1: the
object's outer layer of voxels, ...), each as a share of the true voxels; then the same for the visual
hull of the true masks through the same cameras. Errors at distance 1 are a surface placed within a voxel;
deeper ones are shape the model (or the hull) got wrong. One pass, no turns, in the pipeline's
evaluation precision, at the threshold `recon evaluate` binarises at (the pipeline's, or the one the
run chose on val).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from recon.core import ReconError
from recon.core.bench.sweep import view_counts
from recon.core.contracts.lifting import visual_hull_through
from recon.core.reconstruct.pipeline import declared_threshold
from recon.core.run.checkpoint import load_model
from recon.core.run.datasets import open_split
from recon.core.run.device import inference_precision
from recon.core.run.loader import make_loader
from recon.core.run.predict import forward, select_views

DEPTHS = ("1", "2", "3", ">3")


def shells(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``[2, 4]`` voxel counts: false positives, then false negatives, at distance 1, 2, 3, more."""
    out = np.zeros((2, len(DEPTHS)))
    outside = ndimage.distance_transform_cdt(~truth, metric="chessboard")  # 1: touching the object
    inside = ndimage.distance_transform_cdt(truth, metric="chessboard")  # 1: the object's outer layer
    for row, (wrong, distance) in enumerate(((predicted & ~truth, outside), (~predicted & truth, inside))):
        d = np.minimum(distance[wrong], len(DEPTHS))
        out[row] = np.bincount(d, minlength=len(DEPTHS) + 1)[1:]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder (its checkpoints/best.pt)")
    parser.add_argument("dataset", type=Path, help="a dataset of the pipeline's views (its test split is read)")
    parser.add_argument("--views", help="view counts, e.g. 1,3,8 (default: all of the pipeline's)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:
        spec, model, payload = load_model(args.run / "checkpoints" / "best.pt")
        views = tuple(spec.data.views)
        counts = view_counts(args.views, len(views))
        split = open_split(spec, args.dataset, "test")
        threshold, _ = declared_threshold(spec, payload)
        precision = inference_precision(spec.eval.precision, torch.device("cpu"))
        model.eval()
        totals = {k: np.zeros((2, 2, len(DEPTHS))) for k in counts}  # [model or hull, FP or FN, depth]
        true_voxels = 0.0
        with torch.inference_mode():
            for batch in make_loader(split, spec.eval.batch_size, 0):
                truth = batch["voxels"].numpy() > 0.5
                true_voxels += truth.sum()
                for k in counts:
                    chosen = select_views(batch, views[:k])
                    predicted = torch.sigmoid(forward(model, chosen, precision).logits).numpy() >= threshold
                    hull = visual_hull_through(chosen["masks"] > 0.5, chosen["cameras"], truth.shape[-1]).numpy()
                    for i in range(len(truth)):
                        totals[k][0] += shells(predicted[i], truth[i])
                        totals[k][1] += shells(hull[i], truth[i])
    except ReconError as e:  # a bad run, dataset or --views: the message and exit code 2
        parser.error(str(e))
    print(f"per true voxel, by distance from the surface ({', '.join(DEPTHS)}); threshold {threshold:g}")
    columns = [f"{what} {d}" for what in ("false positives", "false negatives") for d in DEPTHS]
    print("| views | of | " + " | ".join(columns) + " |")
    print("|---|---|" + "---|" * len(columns))
    for k in counts:
        for who, t in zip(("model", "true hull"), totals[k]):
            print(f"| {k} | {who} | " + " | ".join(f"{v / true_voxels:.4f}" for v in t.ravel()) + " |")


if __name__ == "__main__":
    main()
