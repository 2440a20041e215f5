"""Where an ``inside_hull`` model loses to the hull: per kind of a dataset's test split, the share of the true
voxels inside the model's cap (the hull of its predicted silhouettes), inside the hull of the true masks at the
side the silhouettes are predicted at (what that side alone would cost) and inside the true masks' hull; the
predicted silhouettes' recall and precision per view against the true masks at their side; the model's recall and
precision; and the IoU of the model, of its cap, of the true masks' hull at the silhouettes' side and of the true
hull (one pass, no turns, threshold 0.5).

    python bench/hull_cap.py RUN DATASET [--every N] [--misses N] [--views K]

Any cameras: the five views' or a rig's (each item's own, as evaluation reads them). ``--views K`` keeps the
first K of the pipeline's views, as evaluation by number of views does.
``--misses`` measures the cap (and the model under it) as if the run's fuser forgave that many views'
silhouettes (``hull_misses``) instead of the number it was trained with.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from recon.core import FusionOutput, ReconError
from recon.core.contracts.lifting import visual_hull_through
from recon.core.data.dataset import MultiViewDataset
from recon.core.run.checkpoint import load_model


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder of a pipeline whose lift fuser has inside_hull")
    parser.add_argument("dataset", type=Path, help="a dataset of the pipeline's views (its test split)")
    parser.add_argument("--every", type=int, default=1, help="take every N-th sample")
    parser.add_argument("--misses", type=int, help="the cap's hull_misses at this evaluation (default: the run's)")
    parser.add_argument("--views", type=int, help="keep the first K of the pipeline's views (default: all)")
    args = parser.parse_args()
    try:
        spec, model, _ = load_model(args.run / "checkpoints" / "best.pt")
    except ReconError as e:
        parser.error(str(e))  # exits 2
    if not getattr(model.fuser, "inside_hull", False):
        parser.error(f"{args.run}'s fuser does not keep its prediction inside a hull (inside_hull)")
    if args.misses is not None:
        if args.misses < 0:
            parser.error(f"--misses must be 0 or more, got {args.misses}")
        model.fuser.hull_misses = args.misses
    model.eval()
    views = tuple(spec.data.views)
    if args.views is not None:
        if not 1 <= args.views <= len(views):
            parser.error(f"--views must be 1 to {len(views)} (the pipeline's views), got {args.views}")
        views = views[:args.views]
    data = MultiViewDataset(args.dataset, "test", views=views, image_size=spec.data.image_size)
    rows: dict[str, list[tuple[float, ...]]] = {}
    for i in range(0, len(data), args.every):
        item = data[i]
        with torch.no_grad():
            out = model(item["images"][None], views, cameras=item["cameras"][None])
            cap = model.fuser.bound(FusionOutput(None, None, out.aux), model.resolution)
            silhouettes = out.aux["hit"][0] > 0  # [V, h, w], the cap's maps
            # A pixel of the silhouettes' side is the object's if any image pixel inside it is.
            seen = F.adaptive_max_pool2d(item["masks"].float(), silhouettes.shape[-2:]) > 0.5
            at_side = model.fuser.bound(FusionOutput(None, None, {"hit": seen[None].float() - 0.5,
                                                                  "cameras": out.aux["cameras"]}), model.resolution)
        predicted = (out.logits[0] > 0).numpy()
        truth, cap, at_side = item["voxels"].numpy() > 0.5, cap[0].numpy() > 0, at_side[0].numpy() > 0
        hull = visual_hull_through(item["masks"][None] > 0.5, item["cameras"][None], model.resolution)[0].numpy()
        both = (silhouettes & seen).sum(dim=(1, 2)).float()
        rows.setdefault(item["kind"], []).append(
            ((cap & truth).sum() / truth.sum(), (at_side & truth).sum() / truth.sum(),
             (hull & truth).sum() / truth.sum(),
             float((both / seen.sum(dim=(1, 2)).clamp(min=1)).mean()),
             float((both / silhouettes.sum(dim=(1, 2)).clamp(min=1)).mean()),
             (predicted & truth).sum() / truth.sum(), (predicted & truth).sum() / max(predicted.sum(), 1),
             iou(predicted, truth), iou(cap, truth), iou(at_side, truth), iou(hull, truth)))
    print("| kind | samples | truth inside the cap | inside the true hull at the silhouettes' side | inside the true "
          "hull | silhouettes' recall | precision | model's recall | precision | IoU model | IoU cap | IoU true hull "
          "at the silhouettes' side | IoU true hull |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for kind, r in sorted(rows.items()):
        print(f"| {kind} | {len(r)} | " + " | ".join(f"{m:.3f}" for m in np.mean(r, axis=0)) + " |")


if __name__ == "__main__":
    main()
