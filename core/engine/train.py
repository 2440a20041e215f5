"""The training loop: Adam(W), cosine annealing, mixed precision, gradient accumulation, early
stopping on validation IoU, checkpoints that resume exactly.

Exact resumption rests on three things: the data order of an epoch is a function of
``(seed, epoch)`` only (:func:`.loop.epoch_generator`), every random state is saved with the
weights, and a checkpoint is only ever taken at a *boundary* (after an optimiser step, or at the
end of an epoch), where the saved state is the whole truth. An interruption between boundaries
goes back to the last one: the half-accumulated gradients are dropped and the batch-norm
statistics those batches moved are put back.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from ..config.loader import dump_pipeline
from ..config.schema import PipelineSpec
from ..errors import CheckpointError, ReconError
from ..evaluation.evaluate import val_threshold
from ..evaluation.metrics import binarize, classification_scores, confusion_matrix
from ..evaluation.thresholds import ThresholdSweep, choose_threshold
from ..model.builder import build_loss, build_model
from .checkpoint import (read_checkpoint, rng_state, save_checkpoint, set_rng_state, stored_pipeline,
                         update_checkpoint, without_pretrained)
from .datasets import open_split
from .device import fast_layout, free_cached_memory, grad_scaler, pick_device
from .loop import forward, make_loader, predict, to_device
from .progress import TrainingDisplay
from .run_folder import RunFolder


class NonFiniteLoss(ReconError):
    """The loss became NaN or infinite; the run stopped and kept its last good checkpoint."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during training, after ``last.pt`` was saved (when it could be)."""


# A callback sees every boundary: ``callback(event, trainer)`` with event "step" or "epoch".
Callback = Callable[[str, "Trainer"], None]


@dataclass
class EpochSums:
    """Running sums of one epoch's training batches."""

    loss: float = 0.0
    terms: dict[str, float] = field(default_factory=dict)
    batches: int = 0
    samples: int = 0
    seconds: dict[str, float] = field(default_factory=lambda: {"data": 0.0, "forward": 0.0, "backward": 0.0})

    def add(self, total: float, terms: dict[str, torch.Tensor], samples: int, times: Sequence[float]) -> None:
        self.loss += total
        for name, value in terms.items():
            self.terms[name] = self.terms.get(name, 0.0) + float(value)
        self.batches += 1
        self.samples += samples
        for key, t in zip(("data", "forward", "backward"), times):
            self.seconds[key] += t

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(self.__dict__)


@dataclass
class Boundary:
    """The training state at the last point where a checkpoint tells the whole truth."""

    epoch: int
    step: int
    sums: dict[str, Any]
    rng: dict[str, Any]
    buffers: dict[str, torch.Tensor]


@dataclass
class TrainResult:
    run: RunFolder
    epochs: int  # epochs finished
    best_epoch: int
    best_val_iou: float
    threshold: float
    stopped: str  # "finished", "early stopping", "nothing to train"


def _sync(device: torch.device) -> None:
    # Without it, CUDA's asynchronous launches would bill one phase's time to the next.
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _optional_tensorboard(run: RunFolder):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: metrics.jsonl holds the same numbers
        return None
    return SummaryWriter(str(run.tensorboard))


class Trainer:
    def __init__(self, spec: PipelineSpec, data_root: Path, run: RunFolder, *, state: Optional[dict] = None,
                 quiet: bool = False, callbacks: Sequence[Callback] = ()):
        self.spec, self.run, self.data_root = spec, run, Path(data_root)
        t = self.cfg = spec.train
        self.device = pick_device(t.device)
        if state is None:
            torch.manual_seed(t.seed)
            np.random.seed(t.seed)
            import random

            random.seed(t.seed)
        # A resumed model's weights come from the checkpoint, not from a pretrained file.
        self.model = fast_layout(build_model(without_pretrained(spec) if state else spec).to(self.device), self.device)
        self.loss_fn = build_loss(spec).to(self.device)
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = self.scheduler = None  # stays so for a pipeline with nothing to learn (a visual hull)
        if trainable:
            opt = torch.optim.AdamW if t.optimizer == "adamw" else torch.optim.Adam
            self.optimizer = opt(trainable, lr=t.lr, weight_decay=t.weight_decay)
            if t.scheduler == "cosine":
                self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, T_max=t.epochs)
            else:
                self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda epoch: 1.0)
        self.scaler = grad_scaler(t, self.device)
        self.train_set = open_split(spec, self.data_root, "train", augment=True)
        self.val_set = open_split(spec, self.data_root, "val")
        if len(self.train_set) == 0 or len(self.val_set) == 0:
            raise ReconError(f"dataset {self.data_root} has {len(self.train_set)} train and {len(self.val_set)} "
                             "val samples; training needs both (raise data.samples or the split fractions)")
        self.callbacks = list(callbacks)
        self.display = TrainingDisplay(t.epochs, quiet=quiet)
        self.epoch = self.step = 0
        self.sums = EpochSums()
        self.best_iou, self.best_epoch, self.since_best = -math.inf, -1, 0
        self.threshold = 0.5
        self.writer = None  # a tensorboard SummaryWriter while fit() runs, when tensorboard is installed
        if state is not None:
            self._load_state(state)
        self._boundary = self._mark()
        self._consistent = True

    # Checkpoints ------------------------------------------------------------------------

    def _mark(self) -> Boundary:
        buffers = {k: v.detach().clone() for k, v in self.model.named_buffers()}
        return Boundary(self.epoch, self.step, self.sums.to_dict(), rng_state(), buffers)

    def _state(self, b: Boundary) -> dict[str, Any]:
        return {
            "epoch": b.epoch, "step": b.step, "sums": b.sums, "rng": b.rng,
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "best": {"val_iou": self.best_iou, "epoch": self.best_epoch, "since": self.since_best},
            "threshold": self.threshold, "threshold_source": "val-raw",
            "data_root": str(self.data_root),
        }

    def _save(self, path: Path) -> None:
        save_checkpoint(path, spec=self.spec, model=self.model, **self._state(self._boundary))

    def _load_state(self, state: dict) -> None:
        if self.optimizer is None or "optimizer" not in state:
            raise CheckpointError(f"{self.run.last} holds no training state to resume: its pipeline has nothing to train")
        try:
            self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.scaler.load_state_dict(state["scaler"])
            self.epoch, self.step = state["epoch"], state["step"]
            self.sums = EpochSums(**state["sums"])
            best = state["best"]
            self.best_iou, self.best_epoch, self.since_best = best["val_iou"], best["epoch"], best["since"]
            self.threshold = state["threshold"]
        except (KeyError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"{self.run.last} does not hold a resumable training state: {e}") from e
        set_rng_state(state["rng"])

    # The loop ---------------------------------------------------------------------------

    def fit(self) -> TrainResult:
        if self.optimizer is None:
            return self._without_training()
        t = self.cfg
        self.writer = _optional_tensorboard(self.run)
        stopped = "finished"
        try:
            while self.epoch < t.epochs:
                # Checked first, so a run resumed from the epoch that ran out of patience stops too.
                if t.early_stopping_patience and self.since_best >= t.early_stopping_patience:
                    stopped = "early stopping"
                    self.display.print(f"early stopping: no better val IoU for {self.since_best} epochs")
                    break
                self._epoch()
        except KeyboardInterrupt as e:
            self.display.close()
            raise self._interrupted() from e
        finally:
            self.display.close()
            if self.writer is not None:
                self.writer.close()
        self._store_val_threshold()
        return TrainResult(self.run, self.epoch, self.best_epoch, self.best_iou, self.threshold, stopped)

    def _without_training(self) -> TrainResult:
        """A model with no trainable parameter: validated once and checkpointed as it is."""
        val = self._validate()
        self.best_iou, self.best_epoch, self.threshold = val["val_iou"], 0, val["val_threshold"]
        for path in (self.run.best, self.run.last):
            save_checkpoint(path, spec=self.spec, model=self.model, epoch=0, threshold=self.threshold,
                            threshold_source="val-raw")
        self.display.print(f"nothing to train in '{self.spec.name}': val IoU {self.best_iou:.4f}")
        self._store_val_threshold()
        return TrainResult(self.run, 0, 0, self.best_iou, self.threshold, "nothing to train")

    def _store_val_threshold(self) -> None:
        """Choose the threshold of best.pt on val, after post-processing, and store it there.

        The model is left holding the best weights.
        """
        if self.spec.eval.threshold != "val" or not self.run.best.is_file():
            return
        self.model.load_state_dict(read_checkpoint(self.run.best)["model"])
        self.threshold, sweep = val_threshold(self.model, self.spec, self.data_root, self.device)
        update_checkpoint(self.run.best, threshold=self.threshold, threshold_source="val",
                          val_sweep={str(k): v for k, v in sweep.items()}, val_sweep_of=list(self.spec.eval.sweep))

    def _batches_per_epoch(self) -> int:
        t = self.cfg
        n = len(self.train_set)
        # A ragged last batch of one would break batch norm; it joins the next epoch's order instead.
        batches = n // t.batch_size if n >= t.batch_size else 1
        return min(batches, t.max_steps_per_epoch or batches)

    def _epoch(self) -> None:
        t, device = self.cfg, self.device
        n_batches = self._batches_per_epoch()
        windows = math.ceil(n_batches / t.accumulation_steps)
        loader = make_loader(self.train_set, t.batch_size, self.spec.data.num_workers, seed=t.seed, epoch=self.epoch,
                             shuffle=True, start=self.step * t.accumulation_steps * t.batch_size,
                             drop_last=len(self.train_set) >= t.batch_size)
        self.display.start_epoch(self.epoch, windows, done=self.step)
        start = time.perf_counter()
        self.model.train()
        batches = iter(loader)
        for window in range(self.step, windows):
            first = window * t.accumulation_steps
            size = min(t.accumulation_steps, n_batches - first)
            for _ in range(size):
                self._train_batch(batches, size)
            self._consistent = False
            self._optimizer_step()
            self.step = window + 1
            self._boundary, self._consistent = self._mark(), True
            self.display.step(self.step, self.sums.loss / self.sums.batches, self.sums.samples)
            self._notify("step")
        del batches, loader
        train_seconds = time.perf_counter() - start

        val = self._validate()
        self._consistent = False
        record = self._record(val, train_seconds)
        self.scheduler.step()
        improved = record["val_iou"] > self.best_iou
        if improved:
            self.best_iou, self.best_epoch, self.since_best = record["val_iou"], self.epoch, 0
            self.threshold = record["val_threshold"]
        else:
            self.since_best += 1
        # Logged before the checkpoint: a resume drops lines of epochs its checkpoint has not seen.
        self._log(record)
        self.epoch, self.step, self.sums = self.epoch + 1, 0, EpochSums()
        self._boundary, self._consistent = self._mark(), True
        self._save(self.run.last)
        if improved:
            self._save(self.run.best)
        free_cached_memory(device)
        self.display.end_epoch(record, self.best_iou)
        self._notify("epoch")

    def _train_batch(self, batches, window_size: int) -> None:
        t0 = time.perf_counter()
        batch = to_device(next(batches), self.device)
        t1 = time.perf_counter()
        logits = forward(self.model, batch, self.cfg, self.device)
        total, terms = self.loss_fn.breakdown(logits, batch["voxels"])
        value = float(total.detach())  # one sync per batch: the loss is checked and logged anyway
        t2 = time.perf_counter()
        if not math.isfinite(value):
            self._non_finite(value, terms)
        self.scaler.scale(total / window_size).backward()
        _sync(self.device)
        t3 = time.perf_counter()
        self.sums.add(value, terms, len(batch["ids"]), (t1 - t0, t2 - t1, t3 - t2))

    def _optimizer_step(self) -> None:
        if self.cfg.grad_clip:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)

    def _non_finite(self, value: float, terms: dict[str, torch.Tensor]) -> None:
        detail = ", ".join(f"{k}={float(v):.4g}" for k, v in terms.items())
        kept = (f"{self.run.last} holds the last good state (after epoch {self.epoch})" if self.run.last.exists()
                else "no checkpoint was written yet")
        raise NonFiniteLoss(
            f"the loss became {value} at epoch {self.epoch + 1}, step {self.step + 1} ({detail}); training stopped "
            f"and {kept}. Try a lower train.lr, train.grad_clip=1.0, or train.amp=false"
        )

    def _validate(self) -> dict[str, Any]:
        """Val loss, and the IoU and accuracy of the raw output at the best threshold of the sweep
        (or at the declared one). Post-processing is left to evaluation: it is costly per epoch."""
        start = time.perf_counter()
        e = self.spec.eval
        thresholds = e.sweep if e.threshold == "val" else [e.threshold]
        sweep = ThresholdSweep(thresholds)
        confusion = {th: np.zeros((2, 2), np.int64) for th in thresholds}
        loss, terms, batches = 0.0, {}, 0
        loader = make_loader(self.val_set, e.batch_size, self.spec.data.num_workers)
        for batch, probs, logits in predict(self.model, loader, self.cfg, self.device):
            total, parts = self.loss_fn.breakdown(logits, batch["voxels"])
            loss, batches = loss + float(total), batches + 1
            for name, value in parts.items():
                terms[name] = terms.get(name, 0.0) + float(value)
            gt = batch["voxels"].cpu().numpy() > 0.5
            sweep.update(probs, gt)
            for th in thresholds:
                confusion[th] += confusion_matrix(binarize(probs, th), gt)
        ious = sweep.compute()
        best = choose_threshold(ious)
        return {
            "val_loss": loss / batches, "val_terms": {k: v / batches for k, v in terms.items()},
            "val_iou": ious[best], "val_accuracy": classification_scores(confusion[best])["accuracy"],
            "val_threshold": best, "time_val": time.perf_counter() - start,
        }

    def _record(self, val: dict[str, Any], train_seconds: float) -> dict[str, Any]:
        s = self.sums
        return {
            "epoch": self.epoch,
            "loss": s.loss / s.batches,
            "terms": {k: v / s.batches for k, v in s.terms.items()},
            **val,
            "lr": self.optimizer.param_groups[0]["lr"],
            "samples_per_s": s.samples / max(train_seconds, 1e-9),
            "time_data": s.seconds["data"], "time_forward": s.seconds["forward"],
            "time_backward": s.seconds["backward"],
            "seconds": train_seconds + val["time_val"],
        }

    def _log(self, record: dict[str, Any]) -> None:
        self.run.append_metrics(record)
        writer = self.writer
        if writer is None:
            return
        scalars = {"train/loss": record["loss"], "val/loss": record["val_loss"], "val/iou": record["val_iou"],
                   "val/accuracy": record["val_accuracy"], "lr": record["lr"]}
        scalars.update({f"train/{k}": v for k, v in record["terms"].items()})
        for key, value in scalars.items():
            writer.add_scalar(key, value, record["epoch"])

    def _notify(self, event: str) -> None:
        for callback in self.callbacks:
            callback(event, self)

    def _interrupted(self) -> Interrupted:
        if self._consistent:
            b = self._boundary
            # Back to the boundary: the batch-norm statistics of the dropped batches are undone.
            with torch.no_grad():
                for name, buf in self.model.named_buffers():
                    buf.copy_(b.buffers[name])
            self._save(self.run.last)
            where = f"epoch {b.epoch + 1}, step {b.step}" if b.step else f"the start of epoch {b.epoch + 1}"
            message = f"interrupted: saved {self.run.last} at {where}"
        else:
            message = f"interrupted during an optimiser step; {self.run.last} keeps the state before it"
        message += f". Resume with: recon train --resume {self.run.root}"
        self.display.console.print(message, highlight=False)  # even when quiet: the user must know how to go on
        return Interrupted(message)


def start(spec: PipelineSpec, data_root: Path, out: Optional[str | Path] = None, *, quiet: bool = False,
          callbacks: Sequence[Callback] = ()) -> Trainer:
    """A trainer for a fresh run in ``out`` (default ``runs/<pipeline>-<time>``)."""
    run = RunFolder.new(out, spec.name)
    run.pipeline.write_text(dump_pipeline(spec))
    return Trainer(spec, data_root, run, quiet=quiet, callbacks=callbacks)


def resume(run_dir: str | Path, data_root: Path | None = None, *, quiet: bool = False,
           callbacks: Sequence[Callback] = ()) -> Trainer:
    """A trainer that continues the run in ``run_dir`` from its ``last.pt``, as if never stopped."""
    from .datasets import dataset_root

    run = RunFolder.existing(run_dir, need="last")
    state = read_checkpoint(run.last)
    spec = stored_pipeline(state, run.last)
    run.keep_metrics_before(state["epoch"])
    root = Path(data_root) if data_root is not None else Path(state.get("data_root") or dataset_root(spec))
    return Trainer(spec, root, run, state=state, quiet=quiet, callbacks=callbacks)
