"""Evaluation of a trained model on one split: the standard metrics of docs/conventions.md (all from
:mod:`.metrics`), after the post-processing chain and on the raw output, with the trivial
predictors beside them.

The threshold is the pipeline's ``eval.threshold``; ``val`` means the best of ``eval.sweep`` on
the validation split, with the post-processing chain applied (what the pipeline outputs), and
never on the split being reported unless that split is ``val`` itself.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np
import torch

from ..config.data import HELDOUT_SETS
from ..config.schema import PipelineSpec
from ..contracts.errors import PipelineError
from ..model.builder import PostprocChain, build_postproc
from ..run.datasets import open_split
from ..run.device import inference_precision
from ..run.loader import make_loader
from ..run.predict import predict, turns
from .metrics import MetricAccumulator, binarize, classification_scores, confusion_matrix, iou
from .thresholds import ThresholdSweep, choose_threshold


@dataclass
class Example:
    """A sample drawn in report.html: its views, ground truth and reconstruction."""

    id: str
    kind: str
    iou: float
    truth: np.ndarray
    occupancy: np.ndarray


@dataclass
class Evaluation:
    report: dict[str, Any]
    ids: list[str] = field(default_factory=list)
    occupancy: Optional[np.ndarray] = None  # bool [N, R, R, R], after post-processing
    probabilities: Optional[np.ndarray] = None  # float16 [N, R, R, R], before it
    examples: list[Example] = field(default_factory=list)


def _loader(spec: PipelineSpec, root: Path, split: str, spread: Optional[tuple[int, int]] = None):
    return make_loader(open_split(spec, root, split), spec.eval.batch_size, spec.data.num_workers, spread=spread)


def val_threshold(model: torch.nn.Module, spec: PipelineSpec, root: Path, device: torch.device,
                  chain: Optional[PostprocChain] = None) -> tuple[float, dict[float, float]]:
    """The threshold of ``eval.sweep`` with the best mean IoU on the *validation* split, after
    the post-processing chain, each sample with as many views as training validates it with
    (``data.val_views``); returns it and the sweep."""
    precision = inference_precision(spec.eval.precision, device)
    loader = _loader(spec, root, "val", spec.data.val_views)
    sweep = sweep_ious(model, loader, precision, chain or build_postproc(spec), spec.eval.sweep,
                       symmetries=turns(spec) > 1)
    return choose_threshold(sweep), sweep


def sweep_ious(model: torch.nn.Module, loader, precision, chain: PostprocChain, thresholds: Sequence[float],
               views: Optional[Sequence[str]] = None, symmetries: bool = False) -> dict[float, float]:
    """The mean IoU over a loader's samples after the post-processing chain at each threshold,
    with only ``views`` of each sample where given."""
    ious: dict[float, list[np.ndarray]] = {t: [] for t in thresholds}
    for batch, probs, _ in predict(model, loader, precision, views=views, symmetries=symmetries):
        gt = batch["voxels"].cpu().numpy() > 0.5
        for t in ious:
            ious[t].append(iou(chain(probs, t), gt))
    return {t: float(np.concatenate(v).mean()) for t, v in ious.items()}


def _summary(acc: MetricAccumulator, threshold: float) -> dict[str, Any]:
    return {**acc.compute(), "threshold": threshold}


# A model whose IoU is this close to a constant predictor's does no better than it: no result.
NEAR_TRIVIAL = 0.02


def trivial_warnings(metrics: dict[str, Any], trivial: dict[str, dict[str, float]]) -> list[str]:
    """What to tell the user when the model predicts (nearly) every voxel occupied, or empty."""
    (_, fp), (_, tp) = metrics["confusion"]
    marked = (fp + tp) / max(sum(map(sum, metrics["confusion"])), 1)
    warnings = []
    for name, what in (("all_full", "occupied"), ("all_empty", "empty")):
        theirs = trivial[name]["iou"]
        if abs(metrics["iou"] - theirs) <= NEAR_TRIVIAL:
            warnings.append(
                f"the model's IoU {metrics['iou']:.4f} is within {NEAR_TRIVIAL} of the {name.replace('_', '-')} "
                f"predictor's ({theirs:.4f}): it does no better than calling every voxel {what} (it marks "
                f"{marked:.1%} of the voxels occupied); an undertrained model, not a result"
            )
    return warnings


class ExamplePicker:
    """The first sample of each shape kind, then the next ones, until ``count`` are kept."""

    def __init__(self, count: int):
        self.count = count
        self.kept: list[Example] = []
        self.spare: list[Example] = []

    def offer(self, example_of, ids: Sequence[str], kinds: Sequence[str]) -> None:
        seen = {e.kind for e in self.kept}
        for i, (sid, kind) in enumerate(zip(ids, kinds)):
            if len(self.kept) >= self.count:
                return
            if kind not in seen:
                self.kept.append(example_of(i))
                seen.add(kind)
            elif len(self.spare) < self.count:
                self.spare.append(example_of(i))

    def examples(self) -> list[Example]:
        return (self.kept + self.spare)[: self.count]


def evaluate(model: torch.nn.Module, spec: PipelineSpec, root: Path, device: torch.device, *,
             split: str = "test", threshold: float, keep_predictions: bool = False) -> Evaluation:
    """Every metric of the split at ``threshold``: after the chain (``metrics``), raw (``raw``),
    the sweep, per kind, per number of views, and the trivial predictors."""
    start = time.perf_counter()
    chain = build_postproc(spec)
    post, raw = MetricAccumulator(), MetricAccumulator()
    raw_sweep = ThresholdSweep(spec.eval.sweep)
    post_sweep: dict[float, list[np.ndarray]] = {t: [] for t in spec.eval.sweep}
    trivial = {"all_empty": [], "all_full": []}
    trivial_confusion = {k: np.zeros((2, 2), np.int64) for k in trivial}
    ids, occupancy, probabilities = [], [], []
    picker = ExamplePicker(spec.eval.report_samples)
    averaged = turns(spec)
    precision = inference_precision(spec.eval.precision, device)
    for batch, probs, _ in predict(model, _loader(spec, root, split), precision, symmetries=averaged > 1):
        gt = batch["voxels"].cpu().numpy() > 0.5
        occ = chain(probs, threshold)
        post.update(occ, gt, ids=batch["ids"], kinds=batch["kinds"])
        raw.update(binarize(probs, threshold), gt, ids=batch["ids"], kinds=batch["kinds"])
        raw_sweep.update(probs, gt)
        for t in post_sweep:
            post_sweep[t].append(iou(occ if t == threshold else chain(probs, t), gt))
        for name, fill in (("all_empty", False), ("all_full", True)):
            constant = np.full_like(gt, fill)
            trivial[name].append(iou(constant, gt))
            trivial_confusion[name] += confusion_matrix(constant, gt)
        sample_iou = iou(occ, gt)
        picker.offer(lambda i: Example(batch["ids"][i], batch["kinds"][i], float(sample_iou[i]), gt[i], occ[i]),
                     batch["ids"], batch["kinds"])
        ids += batch["ids"]
        if keep_predictions:
            occupancy.append(occ)
            probabilities.append(probs.astype(np.float16))

    metrics = _summary(post, threshold)
    report = {
        "split": split,
        "samples": metrics["samples"],
        "threshold": threshold,
        "postproc": repr(chain),
        "turns": averaged,
        "precision": precision.record(),
        "metrics": metrics,
        "raw": _summary(raw, threshold),
        "confusion": metrics["confusion"],
        "per_kind": metrics["per_kind"],
        "per_views": per_views(model, spec, root, device, split, threshold, chain, metrics["iou"]),
        "sweep": {
            "raw": {str(t): v for t, v in raw_sweep.compute().items()},
            "postproc": {str(t): float(np.concatenate(v).mean()) for t, v in post_sweep.items()},
        },
        "trivial": {
            name: {"iou": float(np.concatenate(v).mean()),
                   "voxel_accuracy": classification_scores(trivial_confusion[name])["accuracy"]}
            for name, v in trivial.items()
        },
    }
    report["warnings"] = trivial_warnings(metrics, report["trivial"])
    report["seconds"] = time.perf_counter() - start
    return Evaluation(
        report, ids,
        np.concatenate(occupancy) if keep_predictions else None,
        np.concatenate(probabilities) if keep_predictions else None,
        picker.examples(),
    )


def per_views(model, spec: PipelineSpec, root: Path, device: torch.device, split: str, threshold: float,
              chain: PostprocChain, full_iou: float) -> dict[str, dict[str, Any]]:
    """IoU after the chain with the first k of the pipeline's views, k = 1..V.

    A fuser that serves only the views it was trained on (``any_views`` false) is evaluated with
    all of them only.
    """
    views = list(spec.data.views)
    out = {str(len(views)): {"views": views, "iou": full_iou}}
    if not getattr(model.fuser, "any_views", False):
        return out
    precision = inference_precision(spec.eval.precision, device)
    for k in range(1, len(views)):
        ious = [iou(chain(probs, threshold), batch["voxels"].cpu().numpy() > 0.5)
                for batch, probs, _ in predict(model, _loader(spec, root, split), precision, views[:k],
                                               symmetries=spec.eval.symmetries)]
        out[str(k)] = {"views": views[:k], "iou": float(np.concatenate(ious).mean())}
    return dict(sorted(out.items(), key=lambda kv: int(kv[0])))


def resolve_threshold(model, spec: PipelineSpec, payload: dict[str, Any], root: Path,
                      device: torch.device, has_val: bool = True) -> dict[str, Any]:
    """``{threshold, source, val_sweep}``: the declared threshold, the one chosen on val and stored
    in the checkpoint, or one chosen on val now (refused where the data has no val split: ``has_val``)."""
    declared = spec.eval.threshold
    if declared != "val":
        return {"threshold": float(declared), "source": "pipeline", "val_sweep": None}
    if (payload.get("threshold_source") == "val" and payload.get("val_sweep_of") == list(spec.eval.sweep)
            and payload.get("val_symmetries", False) == spec.eval.symmetries):
        return {"threshold": float(payload["threshold"]), "source": "val", "val_sweep": payload.get("val_sweep")}
    if not has_val:
        raise PipelineError(
            "the pipeline's eval.threshold is val and the checkpoint holds no threshold chosen on val with these "
            f"settings (eval.sweep, eval.symmetries), while {root} has no val split to choose one on: evaluate on the "
            "dataset it was trained on first, or with the symmetries it was trained with"
        )
    t, sweep = val_threshold(model, spec, root, device)
    return {"threshold": t, "source": "val", "val_sweep": {str(k): v for k, v in sweep.items()}}


@dataclass
class Written:
    report: dict[str, Any]
    json: Path
    html: Path
    predictions: Optional[Path]


def output_paths(out: Path, split: str) -> tuple[Path, Path, Path]:
    """report.json, report.html, predictions.npz; another split than test gets a suffix, so
    evaluating val (or a folder of meshes: ``meshes-<name>``) never overwrites the test report."""
    stem = "report" if split == "test" else f"report-{split}"
    pred = "predictions" if split == "test" else f"predictions-{split}"
    return out / f"{stem}.json", out / f"{stem}.html", out / f"{pred}.npz"


DATASET_SPLITS: tuple[str, ...] = ("train", "val", "test")
HULL_PIPELINE = "visual_hull"  # what --against-hull sets beside the model: the hull of the true masks


def check_split(split: str) -> None:
    """Refuse a split that is neither one of the dataset's nor a held-out set, listing the known ones."""
    if split not in DATASET_SPLITS and split not in HELDOUT_SETS:
        known = "; ".join(f"{name} ({held.summary}, {held.samples} samples)" for name, held in HELDOUT_SETS.items())
        raise PipelineError(f"unknown split {split!r}: the dataset's are {', '.join(DATASET_SPLITS)}; the held-out "
                            f"sets (docs/generalisation.md) are {known}")


def hull_beside(spec: PipelineSpec, root: Path, device: torch.device, split: str,
                metrics: dict[str, Any]) -> dict[str, Any]:
    """The visual hull of the true masks (the ``visual_hull`` pipeline, nothing trained) on the split the model
    was evaluated on, read as ``spec`` reads it: its IoU beside the model's (``metrics``), overall and per kind."""
    from ..config.loader import load_pipeline
    from ..model.builder import build_model

    hull = load_pipeline(HULL_PIPELINE)
    hull = hull.model_copy(update={"data": spec.data, "eval": hull.eval.model_copy(update={
        "batch_size": spec.eval.batch_size, "precision": spec.eval.precision, "symmetries": False,
        "report_samples": 0})})
    threshold = float(hull.eval.threshold)
    report = evaluate(build_model(hull).to(device), hull, root, device, split=split, threshold=threshold).report
    theirs = report["metrics"]
    return {"pipeline": HULL_PIPELINE, "masks": "true", "threshold": threshold,
            **{key: theirs[key] for key in ("iou", "iou_pooled", "fscore_1pct")},
            "lead": metrics["iou"] - theirs["iou"],
            "per_kind": {kind: {"model": mine["iou"], "hull": theirs["per_kind"][kind]["iou"],
                                "lead": mine["iou"] - theirs["per_kind"][kind]["iou"]}
                         for kind, mine in metrics["per_kind"].items()}}


def evaluate_checkpoint(checkpoint: Path, *, data: Optional[Path] = None, split: Optional[str] = None,
                        out: Optional[Path] = None, save_predictions: bool = False,
                        quiet: bool = False, symmetries: Optional[bool] = None, precision: Optional[str] = None,
                        against_precision: Optional[str] = None, meshes: Optional[Path] = None,
                        against_hull: bool = False) -> Written:
    """Evaluate a checkpoint and write its report (and predictions) into ``out``: by default the
    run folder the checkpoint belongs to, else the checkpoint's folder. ``symmetries`` and
    ``precision`` override the stored pipeline's ``eval.symmetries`` and ``eval.precision``;
    ``against_precision`` also sets the split in that precision beside it (``precision_check``).
    ``meshes``: a folder of meshes, rendered as the pipeline's data (into ``data``, by default a
    folder of datasets/) and evaluated whole, its report ``report-meshes-<folder name>.json``.
    ``split`` may name a held-out set (``HELDOUT_SETS``): generated likewise and evaluated whole, its report
    ``report-<name>.json``. ``against_hull``: the visual hull of the true masks on the same samples, set beside
    the model per kind (``hull``)."""
    from ..run.checkpoint import load_model, read_checkpoint
    from ..run.datasets import dataset_root, ensure_dataset, heldout_test_set, mesh_test_set
    from ..run.device import fast_layout, pick_device
    from ..run.run_folder import RunFolder
    from .precision import compare_precisions
    from .report import write_html_report, write_json

    checkpoint = Path(checkpoint)
    payload = read_checkpoint(checkpoint)
    spec, model, payload = load_model(checkpoint, payload)
    given = {k: v for k, v in {"symmetries": symmetries, "precision": precision}.items() if v is not None}
    spec = spec.model_copy(update={"eval": spec.eval.model_copy(update=given)})
    split = split or spec.eval.split
    check_split(split)
    # A model trained on a GPU is still evaluated on a machine without one.
    device = pick_device(spec.train.device if torch.cuda.is_available() else "cpu")
    fast_layout(model.to(device), device)
    named = f"meshes-{Path(meshes).name}" if meshes is not None else split  # what the report is named by
    if meshes is not None:
        spec, root = mesh_test_set(spec, meshes, data, progress=not quiet)
        split = "test"
    elif split in HELDOUT_SETS:
        spec, root = heldout_test_set(spec, split, data, progress=not quiet)
        split = "test"
    else:
        root = Path(data) if data is not None else Path(payload.get("data_root") or dataset_root(spec))
    ensure_dataset(spec, root, progress=not quiet)
    run = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else None
    run = RunFolder(run) if run is not None and (run / "pipeline.yaml").is_file() else None
    out = Path(out) if out is not None else (run.root if run else checkpoint.parent)
    out.mkdir(parents=True, exist_ok=True)

    chosen = resolve_threshold(model, spec, payload, root, device, has_val=named in DATASET_SPLITS)
    # First, so an --against-precision that cannot be compared is refused before the long part.
    check = None if against_precision is None else compare_precisions(model, spec, root, device, split,
                                                                       chosen["threshold"], against_precision)
    result = evaluate(model, spec, root, device, split=split, threshold=chosen["threshold"],
                      keep_predictions=save_predictions)
    report = {"pipeline": spec.name, "checkpoint": str(checkpoint), "run": str(run.root) if run else None,
              "dataset": str(root), "epoch": payload.get("epoch"), "threshold_info": chosen, **result.report,
              "settings": spec.model_dump(mode="json")}  # what `recon compare` sets side by side
    if check is not None:
        report["precision_check"] = check
    if meshes is not None:
        report["meshes"] = str(meshes)
    if named in HELDOUT_SETS:
        report["split"], report["heldout"] = named, asdict(HELDOUT_SETS[named])
    if against_hull:
        report["hull"] = hull_beside(spec, root, device, split, report["metrics"])
    json_path, html_path, pred_path = output_paths(out, named)
    write_json(report, json_path)
    write_html_report(report, run.read_metrics() if run else [], result.examples, root, spec.data.views, html_path)
    if save_predictions:
        np.savez_compressed(pred_path, ids=np.array(result.ids), occupancy=result.occupancy,
                            probabilities=result.probabilities)
    return Written(report, json_path, html_path, pred_path if save_predictions else None)
