"""One split in two inference precisions, side by side: what a reduced precision changes.

``recon evaluate --precision bfloat16 --against-precision float32`` runs the model on each batch
in both, binarises both through the same post-processing chain at the same threshold, and counts
the voxels whose occupancy differs, so the cost of a precision is measured on the data, not
assumed from the rounding of one layer.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config.schema import PipelineSpec
from ..contracts.errors import PipelineError
from ..model.builder import build_postproc
from ..run.datasets import open_split
from ..run.device import inference_precision
from ..run.loader import make_loader, to_device
from ..run.predict import forward, probabilities, turns
from .metrics import binarize, iou


@torch.inference_mode()
def compare_precisions(model: torch.nn.Module, spec: PipelineSpec, root: Path, device: torch.device, split: str,
                       threshold: float, against: str) -> dict[str, Any]:
    """The split's IoU (after the chain, and raw) in ``spec.eval.precision`` and in ``against``,
    the voxels whose occupancy differs between them, the largest change of a probability, and the
    model's seconds over the split in each."""
    model.eval()
    chain = build_postproc(spec)
    pair = [inference_precision(spec.eval.precision, device), inference_precision(against, device)]
    names = [p.name for p in pair]
    if names[0] == names[1]:
        raise PipelineError(
            f"--against-precision {against}: the evaluation itself runs in {pair[0].describe()}; set another "
            f"precision beside it ({', '.join(n for n in ('float32', 'bfloat16', 'float16') if n != names[0])})"
        )
    loader = make_loader(open_split(spec, root, split), spec.eval.batch_size, spec.data.num_workers)
    ious: list[list[np.ndarray]] = [[], []]
    raw: list[list[np.ndarray]] = [[], []]
    seconds = [0.0, 0.0]
    differ = voxels = samples_differ = 0
    largest = 0.0
    for batch in loader:
        batch = to_device(batch, device)
        gt = batch["voxels"].cpu().numpy() > 0.5
        probs, occupancy = [], []
        for i, precision in enumerate(pair):
            start = time.perf_counter()
            p, _ = probabilities(lambda b, precision=precision: forward(model, b, precision), batch, turns(spec) > 1)
            seconds[i] += time.perf_counter() - start
            p = p.cpu().numpy()
            probs.append(p)
            occupancy.append(chain(p, threshold))
            ious[i].append(iou(occupancy[i], gt))
            raw[i].append(iou(binarize(p, threshold), gt))
        changed = occupancy[0] != occupancy[1]
        differ += int(changed.sum())
        voxels += changed.size
        samples_differ += int(changed.reshape(len(changed), -1).any(axis=1).sum())
        largest = max(largest, float(np.abs(probs[0] - probs[1]).max()))
    mean = [float(np.concatenate(v).mean()) for v in ious]
    return {
        "split": split,
        "threshold": threshold,
        "samples": int(sum(len(v) for v in ious[0])),
        "precisions": {
            name: {"iou": mean[i], "raw_iou": float(np.concatenate(raw[i]).mean()), "model_seconds": seconds[i],
                   **precision.record()}
            for i, (name, precision) in enumerate(zip(names, pair))
        },
        "iou_difference": mean[0] - mean[1],
        "voxels_differ": differ,
        "voxels": voxels,
        "voxels_differ_fraction": differ / max(voxels, 1),
        "samples_differ": samples_differ,
        "max_probability_difference": largest,
    }
