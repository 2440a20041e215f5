"""Threshold sweeps: mean IoU of ``probs >= t`` for several ``t``, and the choice of ``t``.

The threshold is chosen on the validation split and then fixed for the test split
(docs/conventions.md); a sweep on the test split may be reported, never used to choose.
"""

from __future__ import annotations

from typing import Iterable, Mapping

import numpy as np

from ..contracts.errors import ShapeError
from .metrics import as_occupancy, binarize, iou_from_counts, to_numpy, voxel_counts

DEFAULT_THRESHOLDS: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(2, 19))  # 0.1..0.9


class ThresholdSweep:
    """Per-sample IoU at each threshold, fed batch by batch; :meth:`compute` gives the means."""

    def __init__(self, thresholds: Iterable[float] = DEFAULT_THRESHOLDS) -> None:
        self.thresholds = tuple(float(t) for t in thresholds)
        if not self.thresholds:
            raise ValueError("a threshold sweep needs at least one threshold")
        self._ious: dict[float, list[np.ndarray]] = {t: [] for t in self.thresholds}

    def update(self, probs, gt) -> None:
        """Add probabilities ``[B, R, R, R]`` (or ``[R, R, R]``) and their bool ground truth."""
        p, g = to_numpy(probs), as_occupancy(gt, "gt")
        if p.shape != g.shape or p.ndim not in (3, 4):
            raise ShapeError(f"probs {p.shape} and gt {g.shape} must be the same [N,] R, R, R shape")
        if p.ndim == 3:
            p, g = p[None], g[None]
        for t in self.thresholds:
            self._ious[t].append(iou_from_counts(*voxel_counts(binarize(p, t), g)))

    def compute(self) -> dict[float, float]:
        """``{threshold: mean IoU over samples}`` in the order the thresholds were given."""
        if not self._ious[self.thresholds[0]]:
            raise ValueError("no samples were added to the ThresholdSweep; nothing to compute")
        return {t: float(np.concatenate(self._ious[t]).mean()) for t in self.thresholds}


def threshold_sweep(probs, gt, thresholds: Iterable[float] = DEFAULT_THRESHOLDS) -> dict[float, float]:
    """``{threshold: mean IoU}`` of ``probs >= t`` against ``gt`` for each threshold."""
    sweep = ThresholdSweep(thresholds)
    sweep.update(probs, gt)
    return sweep.compute()


def choose_threshold(sweep: Mapping[float, float]) -> float:
    """The threshold with the highest mean IoU in a (validation) sweep.

    Ties go to the threshold nearest 0.5, then to the lower one, so a flat sweep keeps the
    customary 0.5 and the choice does not depend on the order of the sweep.
    """
    if not sweep:
        raise ValueError("cannot choose a threshold from an empty sweep")
    best = max(sweep.values())
    return min(
        (t for t, v in sweep.items() if v == best), key=lambda t: (round(abs(t - 0.5), 9), t)
    )  # round: 0.7 - 0.5 < 0.5 - 0.3 in floats
