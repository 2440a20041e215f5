"""How far a lifting model's predicted rays are from the target's, per shape kind, on one split.

    python bench/ray_depths.py runs/<run>/checkpoints/best.pt --data D [--split test]

For a model whose lift fuser predicts intervals (``intervals: true``): for each view's rays that
meet the object, the mean error of the predicted entry and exit depths in voxels of the lifted
grid, the share of those rays off by more than one voxel at either end, and the share of pixels
whose hit (silhouette) is wrong, through each view's camera (so any rig; depths are fractions of
the span each ray has inside the cube, times the lifted side); and, beside them, the entry and
exit errors of the model's own output grid (thresholded at 0 logits, pooled alike) along the
same rays, where both it and the target meet the object: how much better the 3D network places
the surfaces than each view's rays do. The targets are the fuser's own: the target grid pooled
to the lifted side, a coarse voxel occupied where any of its children is.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from recon.core import PipelineError, ReconError, rays_of_grid
from recon.core.run.checkpoint import load_model
from recon.core.run.datasets import open_split
from recon.core.run.device import inference_precision
from recon.core.run.loader import make_loader
from recon.core.run.predict import forward


def ray_errors(checkpoint: Path, data: Path, split: str) -> dict[str, list[tuple[float, ...]]]:
    """Per shape kind, one row per sample and view: (entry error, exit error, rays off > 1 voxel,
    hit error, the output grid's entry and exit errors)."""
    spec, model, _ = load_model(checkpoint)
    rows = defaultdict(list)
    precision = inference_precision(spec.eval.precision, torch.device("cpu"))
    with torch.inference_mode():
        for batch in make_loader(open_split(spec, data, split), spec.eval.batch_size, 0):
            out = forward(model, batch, precision)
            aux = out.aux
            if not aux or "near" not in aux:
                raise PipelineError(f"{checkpoint}: its fuser predicts no rays; this check needs a lift fuser "
                                    "with intervals: true")
            side = aux["near"].shape[-1]
            target, grid = (F.adaptive_max_pool3d(v[:, None].float(), side)[:, 0] > 0.5
                            for v in (batch["voxels"], out.logits > 0))
            side_h, side_w = aux["hit"].shape[-2:]
            for i in range(aux["hit"].shape[1]):
                camera = aux["cameras"][:, i]
                hit, near, far = rays_of_grid(target, camera, side_h, side_w)
                grid_hit, grid_near, grid_far = rays_of_grid(grid, camera, side_h, side_w)
                entry = (aux["near"][:, i] - near).abs() * side
                exit_ = (aux["far"][:, i] - far).abs() * side
                grid_entry, grid_exit = (grid_near - near).abs() * side, (grid_far - far).abs() * side
                wrong = ((aux["hit"][:, i] > 0) != hit).float().mean(dim=(1, 2))
                for b, kind in enumerate(batch["kinds"]):
                    h, both = hit[b], hit[b] & grid_hit[b]
                    if h.any():  # the grid's errors where both meet the object; none (nan) if the grid misses
                        off = ((entry[b] > 1) | (exit_[b] > 1))[h].float().mean()
                        rows[kind].append(
                            (
                                float(entry[b][h].mean()),
                                float(exit_[b][h].mean()),
                                float(off),
                                float(wrong[b]),
                                float(grid_entry[b][both].mean()),
                                float(grid_exit[b][both].mean()),
                            )
                        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--data", type=Path, required=True, help="the dataset folder")
    parser.add_argument("--split", default="test")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:
        rows = ray_errors(args.checkpoint, args.data, args.split)
    except ReconError as e:  # a bad checkpoint, dataset or split: the message and exit code 2, not a traceback
        parser.error(str(e))
    rows["all"] = [r for kind in sorted(rows) for r in rows[kind]]
    print(
        f"{'kind':10s} {'entry':>6s} {'exit':>6s} {'off>1':>6s} {'hit':>7s} {'grid entry':>11s} {'grid exit':>10s}"
        "   (voxels of the lifted grid; shares)"
    )
    for kind, values in sorted(rows.items(), key=lambda kv: (kv[0] == "all", kv[0])):
        a = np.nanmean(np.asarray(values), axis=0)
        print(f"{kind:10s} {a[0]:6.2f} {a[1]:6.2f} {a[2]:6.3f} {a[3]:7.4f} {a[4]:11.2f} {a[5]:10.2f}")


if __name__ == "__main__":
    main()
