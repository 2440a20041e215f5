"""The evaluation metrics of docs/conventions.md, each defined once.

Every function takes bool grids ``[R, R, R]`` or batches ``[N, R, R, R]`` indexed ``[x, y, z]``
(numpy arrays, or torch tensors, which are converted). Probabilities are turned into occupancy
only by :func:`binarize` (``p >= t``); the metrics refuse float grids so a forgotten threshold
cannot pass silently.

Definitions
-----------
- **IoU** of a sample: ``|P and G| / |P or G|``; 1 when both grids are empty. The split's IoU is
  the mean over samples; the *pooled* IoU is ``sum |P and G| / sum |P or G|`` over the split.
- **Confusion matrix** ``[[TN, FP], [FN, TP]]`` (rows: ground truth Empty, Occupied; columns:
  prediction), pooled over all voxels of all samples. **Voxel accuracy** is ``(TN + TP) / all``.
  Precision, recall and F1 per class (Empty = 0, Occupied = 1), their macro average (plain
  mean over the two classes) and weighted average (weights = support, the number of
  ground-truth voxels of the class), as scikit-learn's ``classification_report`` gives them.
  A ratio 0/0 is 0, as with scikit-learn's ``zero_division=0``; F1 is ``2TP / (2TP + FP + FN)``.
- **Surface points**: the centres of the exposed faces of occupied voxels
  (:mod:`recon.core.contracts.grids`).
- **Chamfer distance** between the surface points A (prediction) and B (ground truth), with
  Euclidean ``|a - b|``, in unit-cube units:
  ``CD_L1 = 0.5 * (mean_a min_b |a-b| + mean_b min_a |a-b|)`` (Occupancy Networks) and
  ``CD_L2 = mean_a min_b |a-b|^2 + mean_b min_a |a-b|^2`` (PyTorch3D, Kaolin). In voxel units
  they are ``CD_L1 * R`` and ``CD_L2 * R^2``. Both grids empty: 0. Exactly one empty: NaN (no
  distance exists); such samples are left out of the split's mean and counted in
  ``chamfer_undefined``.
- **F-Score@tau** (Tatarchenko et al. 2019), ``tau = 0.01`` of the cube's side by default:
  precision = fraction of predicted surface points within ``tau`` (``<=``) of a ground-truth
  point, recall the converse, ``F = 2PR / (P + R)``, 0 when ``P + R = 0``. Exactly one grid empty:
  0; both empty: 1. Face centres of different faces are at least ``sqrt(0.5)`` voxels apart,
  so for ``R <= 70`` (32^3, 64^3) the 1% threshold counts only coincident faces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Hashable, Iterable, Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..contracts.errors import ShapeError
from ..contracts.grids import face_centres_voxel_units

CLASSES: tuple[str, str] = ("empty", "occupied")

FSCORE_TAU = 0.01

# Distances between face centres are sqrt(k)/2 voxels for integers k; this slack keeps a
# threshold that equals such a distance (tau = 1/R, say) on the inclusive side after rounding.
_TIE_SLACK_VOXELS = 1e-9


def to_numpy(x) -> np.ndarray:
    """A numpy view of ``x``; torch tensors are detached and moved to the CPU first."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def binarize(probs, t: float = 0.5) -> np.ndarray:
    """Occupancy from probabilities: ``probs >= t``, as a bool numpy array of the same shape."""
    return to_numpy(probs) >= t


def as_occupancy(x, what: str = "grid") -> np.ndarray:
    """``x`` as a bool numpy array; bool and 0/1 integers pass, anything else is a TypeError."""
    grid = to_numpy(x)
    if grid.dtype == bool:
        return grid
    if np.issubdtype(grid.dtype, np.integer) and np.isin(grid, (0, 1)).all():
        return grid.astype(bool)
    raise TypeError(
        f"{what} must be a bool (or 0/1 integer) occupancy grid, got dtype {grid.dtype}; "
        "binarize probabilities first with binarize(probs, t)"
    )


def as_batches(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    """Validate a prediction and its ground truth; both as bool batches ``[N, R, R, R]``."""
    p, g = as_occupancy(pred, "pred"), as_occupancy(gt, "gt")
    if p.shape != g.shape:
        raise ShapeError(f"pred has shape {p.shape} but gt has shape {g.shape}; they must match")
    if p.ndim == 3:
        p, g = p[None], g[None]
    if p.ndim != 4 or len(set(p.shape[1:])) != 1:
        raise ShapeError(f"expected grids [R, R, R] or batches [N, R, R, R]; got shape {p.shape}")
    return p, g


def voxel_counts(p: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample voxel counts ``(|P and G|, |P|, |G|)`` of bool batches, int64 ``[N]``."""
    flat_p, flat_g = p.reshape(len(p), -1), g.reshape(len(g), -1)
    tp = np.count_nonzero(flat_p & flat_g, axis=1)
    return tp, np.count_nonzero(flat_p, axis=1), np.count_nonzero(flat_g, axis=1)


def iou_from_counts(tp, n_pred, n_gt) -> np.ndarray:
    """IoU ``tp / (n_pred + n_gt - tp)`` from voxel counts; 1 where the union is empty."""
    union = n_pred + n_gt - tp
    return np.where(union > 0, tp / np.maximum(union, 1), 1.0)


def iou(pred, gt) -> np.ndarray:
    """IoU of each sample, float64 ``[N]`` (``[1]`` for a single grid); 1 where both are empty."""
    return iou_from_counts(*voxel_counts(*as_batches(pred, gt)))


def pooled_iou(pred, gt) -> float:
    """``sum |P and G| / sum |P or G|`` over all samples; 1 when every grid is empty."""
    tp, n_pred, n_gt = (c.sum() for c in voxel_counts(*as_batches(pred, gt)))
    return float(iou_from_counts(tp, n_pred, n_gt))


def confusion_matrix(pred, gt) -> np.ndarray:
    """The pooled confusion matrix ``[[TN, FP], [FN, TP]]``, int64 ``[2, 2]``."""
    p, g = as_batches(pred, gt)
    tp, n_pred, n_gt = (int(c.sum()) for c in voxel_counts(p, g))
    return _confusion_from_counts(tp, n_pred, n_gt, p.size)


def _confusion_from_counts(tp: int, n_pred: int, n_gt: int, total: int) -> np.ndarray:
    fp, fn = n_pred - tp, n_gt - tp
    return np.array([[total - tp - fp - fn, fp], [fn, tp]], dtype=np.int64)


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den else 0.0


def classification_scores(confusion) -> dict[str, Any]:
    """Accuracy and per-class scores from a confusion matrix ``[[TN, FP], [FN, TP]]``.

    Returns ``{"accuracy", "empty": {...}, "occupied": {...}, "macro": {...}, "weighted": {...}}``
    where each inner dict has ``precision``, ``recall``, ``f1`` (and ``support`` for the classes);
    0/0 is 0 (scikit-learn's ``zero_division=0``).
    """
    cm = np.asarray(confusion, dtype=np.int64)
    scores: dict[str, Any] = {"accuracy": _ratio(np.trace(cm), cm.sum())}
    for c, name in enumerate(CLASSES):
        tp, fp, fn = cm[c, c], cm[1 - c, c], cm[c, 1 - c]
        scores[name] = {
            "precision": _ratio(tp, tp + fp),
            "recall": _ratio(tp, tp + fn),
            "f1": _ratio(2 * tp, 2 * tp + fp + fn),
            "support": int(cm[c].sum()),
        }
    support = np.array([scores[name]["support"] for name in CLASSES], dtype=np.float64)
    for avg, weights in (("macro", np.ones(2)), ("weighted", support)):
        scores[avg] = {
            key: _ratio(sum(w * scores[name][key] for w, name in zip(weights, CLASSES)), weights.sum())
            for key in ("precision", "recall", "f1")
        }
    return scores


@dataclass(frozen=True)
class SurfaceScores:
    """The surface metrics of one sample, in unit-cube units (see the module's definitions)."""

    chamfer_l1: float
    chamfer_l2: float
    fscore: float
    precision: float
    recall: float


def _lattice_keys(points: np.ndarray, res: int) -> np.ndarray:
    """One int64 per face centre: face centres are on the half-voxel lattice 0, 0.5, ..., R."""
    doubled = np.rint(points * 2).astype(np.int64)
    return (doubled[:, 0] * (2 * res + 1) + doubled[:, 1]) * (2 * res + 1) + doubled[:, 2]


def _nearest(src: np.ndarray, src_keys: np.ndarray, dst: np.ndarray, dst_keys: np.ndarray) -> np.ndarray:
    """Distance from each ``src`` point to its nearest ``dst`` point."""
    d = np.zeros(len(src))
    # Most faces of a good reconstruction coincide with ground-truth faces: they are at
    # distance 0 and need no tree query, which is the costly step.
    far = ~np.isin(src_keys, dst_keys)
    if far.any():
        d[far] = cKDTree(dst).query(src[far])[0]
    return d


def surface_scores(pred, gt, tau: float = FSCORE_TAU) -> SurfaceScores:
    """Chamfer L1/L2 and F-Score@tau of one pair of bool grids ``[R, R, R]``.

    Both come from one nearest-neighbour query in each direction (``scipy.spatial.cKDTree``).
    """
    p, g = as_batches(pred, gt)
    if len(p) != 1:
        raise ShapeError(f"surface_scores takes one grid [R, R, R]; got a batch of {len(p)}")
    res = p.shape[1]
    a, b = face_centres_voxel_units(p[0]), face_centres_voxel_units(g[0])
    if len(a) == 0 or len(b) == 0:
        both_empty = len(a) == len(b)
        score = 1.0 if both_empty else 0.0
        chamfer = 0.0 if both_empty else math.nan
        return SurfaceScores(chamfer, chamfer, score, score, score)
    key_a, key_b = _lattice_keys(a, res), _lattice_keys(b, res)
    d_ab, d_ba = _nearest(a, key_a, b, key_b), _nearest(b, key_b, a, key_a)
    within = tau * res + _TIE_SLACK_VOXELS
    precision = float(np.mean(d_ab <= within))
    recall = float(np.mean(d_ba <= within))
    return SurfaceScores(
        chamfer_l1=float(0.5 * (d_ab.mean() + d_ba.mean()) / res),
        chamfer_l2=float((np.mean(d_ab**2) + np.mean(d_ba**2)) / res**2),
        fscore=_ratio(2 * precision * recall, precision + recall),
        precision=precision,
        recall=recall,
    )


def chamfer_distance(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample ``(CD_L1, CD_L2)`` in unit-cube units, float64 ``[N]`` each; NaN if one is empty."""
    scores = [surface_scores(p, g) for p, g in zip(*as_batches(pred, gt))]
    return np.array([s.chamfer_l1 for s in scores]), np.array([s.chamfer_l2 for s in scores])


def fscore(pred, gt, tau: float = FSCORE_TAU) -> np.ndarray:
    """Per-sample F-Score@tau, float64 ``[N]``."""
    return np.array([surface_scores(p, g, tau).fscore for p, g in zip(*as_batches(pred, gt))])


def _mean(values: Sequence[float]) -> float:
    """Mean over the values that are not NaN; NaN when none is."""
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[~np.isnan(arr)]
    return float(arr.mean()) if len(arr) else math.nan


class MetricAccumulator:
    """Collects the metrics of a split batch by batch; :meth:`compute` gives the summary.

    Voxel-wise counts are pooled as integers; surface metrics are kept per sample, so the
    summary is the same however the split is cut into batches.
    """

    def __init__(self) -> None:
        self.resolution: Optional[int] = None
        self._tp = self._n_pred = self._n_gt = self._voxels = 0
        self._records: list[dict[str, Any]] = []

    def update(
        self,
        pred,
        gt,
        ids: Optional[Iterable[Hashable]] = None,
        kinds: Optional[Iterable[Optional[str]]] = None,
    ) -> None:
        """Add a batch of bool grids ``[B, R, R, R]`` (or one ``[R, R, R]``).

        ``ids`` name the samples in :attr:`per_sample` (default: their running index);
        ``kinds`` (shape kinds, say) group them in ``per_kind``.
        """
        p, g = as_batches(pred, gt)
        if self.resolution is None:
            self.resolution = p.shape[1]
        elif p.shape[1] != self.resolution:
            raise ShapeError(f"batch has resolution {p.shape[1]}, earlier ones {self.resolution}")
        n = len(p)
        start = len(self._records)
        ids = list(range(start, start + n)) if ids is None else list(ids)
        kinds = [None] * n if kinds is None else list(kinds)
        if len(ids) != n or len(kinds) != n:
            raise ValueError(f"batch of {n} samples got {len(ids)} ids and {len(kinds)} kinds")

        tp, n_pred, n_gt = voxel_counts(p, g)
        self._tp += int(tp.sum())
        self._n_pred += int(n_pred.sum())
        self._n_gt += int(n_gt.sum())
        self._voxels += p.size
        for sid, kind, sample_iou, pi, gi in zip(ids, kinds, iou_from_counts(tp, n_pred, n_gt), p, g):
            s = surface_scores(pi, gi)
            self._records.append(
                {"id": sid, "kind": kind, "iou": float(sample_iou), "fscore": s.fscore,
                 "chamfer_l1": s.chamfer_l1, "chamfer_l2": s.chamfer_l2}
            )

    @property
    def per_sample(self) -> list[dict[str, Any]]:
        """One record per sample: ``id, kind, iou, fscore, chamfer_l1, chamfer_l2`` (unit cube)."""
        return [dict(r) for r in self._records]

    def compute(self) -> dict[str, Any]:
        """The split's summary (see the module docstring for every definition).

        Keys: ``samples``, ``resolution``, ``iou``, ``iou_pooled``, ``voxel_accuracy``,
        ``chamfer_l1``, ``chamfer_l2`` (unit cube), ``chamfer_l1_voxels``, ``chamfer_l2_voxels``,
        ``chamfer_undefined`` (samples left out of the Chamfer means), ``fscore_1pct``,
        ``{precision,recall,f1,support}_{empty,occupied}``, ``{macro,weighted}_{precision,recall,f1}``,
        ``confusion`` ``[[TN, FP], [FN, TP]]`` (ints) and
        ``per_kind`` ``{kind: {iou, fscore_1pct, chamfer_l1, samples}}``.
        """
        if not self._records:
            raise ValueError("no samples were added to the MetricAccumulator; nothing to compute")
        cm = _confusion_from_counts(self._tp, self._n_pred, self._n_gt, self._voxels)
        scores = classification_scores(cm)
        records = self._records
        chamfer_l1 = _mean([r["chamfer_l1"] for r in records])
        chamfer_l2 = _mean([r["chamfer_l2"] for r in records])
        out: dict[str, Any] = {
            "samples": len(records),
            "resolution": self.resolution,
            "iou": _mean([r["iou"] for r in records]),
            "iou_pooled": float(iou_from_counts(self._tp, self._n_pred, self._n_gt)),
            "voxel_accuracy": scores["accuracy"],
            "chamfer_l1": chamfer_l1,
            "chamfer_l2": chamfer_l2,
            "chamfer_l1_voxels": chamfer_l1 * self.resolution,
            "chamfer_l2_voxels": chamfer_l2 * self.resolution**2,
            "chamfer_undefined": sum(math.isnan(r["chamfer_l1"]) for r in records),
            "fscore_1pct": _mean([r["fscore"] for r in records]),
        }
        for name in CLASSES:
            for key, value in scores[name].items():
                out[f"{key}_{name}"] = value
        for avg in ("macro", "weighted"):
            for key, value in scores[avg].items():
                out[f"{avg}_{key}"] = value
        out["confusion"] = cm.tolist()
        out["per_kind"] = self._per_kind()
        return out

    def _per_kind(self) -> dict[str, dict[str, Any]]:
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in self._records:
            if r["kind"] is not None:
                groups.setdefault(r["kind"], []).append(r)
        return {
            kind: {
                "iou": _mean([r["iou"] for r in rs]),
                "fscore_1pct": _mean([r["fscore"] for r in rs]),
                "chamfer_l1": _mean([r["chamfer_l1"] for r in rs]),
                "samples": len(rs),
            }
            for kind, rs in sorted(groups.items())
        }
