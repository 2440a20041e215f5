"""The training loop: Adam(W), cosine annealing, mixed precision, gradient accumulation, early
stopping on validation IoU, checkpoints that resume exactly.

Exact resumption rests on three things: the data order of an epoch is a function of
``(seed, epoch)`` only (:func:`.loop.epoch_generator`), every random state is saved with the
weights, and a checkpoint is only ever taken at a *boundary* (after an optimiser step, or at the
end of an epoch), where the saved state is the whole truth. An interruption between boundaries
goes back to the last one: the half-accumulated gradients are dropped and the batch-norm
statistics those batches moved are put back.

Several processes (torch DDP, see :mod:`.distributed`) share one order and one set of metrics;
each keeps its own random streams, which rank 0's checkpoints carry for every rank.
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
from ..contracts.errors import CheckpointError, ReconError
from ..evaluation.evaluate import val_threshold
from ..evaluation.metrics import binarize, classification_scores, confusion_matrix
from ..evaluation.thresholds import ThresholdSweep, choose_threshold
from ..model.builder import build_loss, build_model
from ..run.checkpoint import (
    counts_from_zero,
    fitting_weights,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    stored_pipeline,
    update_checkpoint,
    without_pretrained,
)
from ..run.datasets import open_split
from ..run.device import (
    fast_layout,
    free_cached_memory,
    grad_scaler,
    make_optimizer,
    pick_device,
    precision_note,
    training_precision,
)
from ..run.loader import make_loader, seed_process, to_device
from ..run.predict import forward, predict
from ..run.run_folder import RunFolder
from ..run.stops import raise_if_stopped
from . import distributed
from .average import WeightAverage
from .progress import TrainingDisplay


class NonFiniteLoss(ReconError):
    """The loss, the validation loss or the weights became NaN or infinite; the run stopped and kept
    its last good checkpoint: a state that is not finite is never saved."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during training, after ``last.pt`` was saved (when it could be)."""


# A callback sees every boundary: ``callback(event, trainer)`` with event "step" or "epoch".
Callback = Callable[[str, "Trainer"], None]

_REMEDY = "Try a lower train.lr, train.grad_clip=1.0, or train.amp=false"


def _position(epoch: int, step: int) -> str:
    """Where a boundary is, for the user: ``epoch`` epochs finished and ``step`` steps into the next."""
    return f"at epoch {epoch + 1}, step {step}" if step else f"at the start of epoch {epoch + 1}"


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
    rank_rng: Optional[list[dict[str, Any]]] = None  # every process's streams, when there are several


@dataclass
class TrainResult:
    run: RunFolder
    epochs: int  # epochs finished
    best_epoch: int  # numbered from 1, as everywhere; 0 for a model with nothing to train
    best_val_iou: float
    threshold: float
    stopped: str  # "finished", "early stopping", "nothing to train"

    def summary(self) -> str:
        where = f"checkpoints in {self.run.root / 'checkpoints'}"
        if self.stopped == "nothing to train":
            return (f"nothing to train: val IoU {self.best_val_iou:.4f} of the model as built, threshold "
                    f"{self.threshold:.3g}; {where}")
        return (f"{self.stopped} after {self.epochs} epoch{'s' if self.epochs != 1 else ''}: best val IoU "
                f"{self.best_val_iou:.4f} (epoch {self.best_epoch}), threshold {self.threshold:.3g}; {where}")


def _sync(device: torch.device) -> None:
    # Without it, CUDA's asynchronous launches would bill one phase's time to the next.
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _optional_tensorboard(run: RunFolder):
    """A SummaryWriter into the run's tensorboard/ folder, and the line that says where or why not."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # an install extra: metrics.jsonl and metrics.csv hold the same numbers
        return None, ("TensorBoard: not installed, so no event files are written (pip install 'recon[tensorboard]'); "
                      f"{run.metrics.name} and {run.metrics_csv.name} hold the same numbers")
    return SummaryWriter(str(run.tensorboard)), f"TensorBoard: tensorboard --logdir {run.tensorboard}"


class Trainer:
    def __init__(self, spec: PipelineSpec, data_root: Path, run: RunFolder, *, state: Optional[dict] = None,
                 quiet: bool = False, callbacks: Sequence[Callback] = ()):
        self.spec, self.run, self.data_root = spec, run, Path(data_root)
        t = self.cfg = spec.train
        self.dist = distributed.setup(t.device)
        self.device = distributed.device_for(pick_device(t.device), self.dist)
        if state is None:
            seed_process(t.seed)
        # A resumed or fine-tuned model's weights come from a checkpoint, not from a pretrained file.
        from_checkpoint = state is not None or t.init is not None
        self.model = fast_layout(build_model(without_pretrained(spec) if from_checkpoint else spec).to(self.device),
                                 self.device)
        self.started_from = None if state is not None else self._load_init()
        self.loss_fn = build_loss(spec).to(self.device)
        distributed.seed_rank(t.seed, self.dist)
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = self.scheduler = None  # stays so for a pipeline with nothing to learn (a visual hull)
        if trainable:
            self.optimizer = make_optimizer(trainable, t.optimizer, t.lr, t.weight_decay)
            if t.scheduler == "cosine":
                self.scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, T_max=t.epochs)
            else:
                self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda epoch: 1.0)
        self.scaler = grad_scaler(t, self.device)
        self.average = WeightAverage(self.model, t.ema) if t.ema and self.optimizer is not None else None
        self.train_set = open_split(spec, self.data_root, "train", augment=True)
        self.val_set = open_split(spec, self.data_root, "val")
        fewest = self.dist.world
        if len(self.train_set) < fewest or len(self.val_set) < fewest:
            raise ReconError(f"dataset {self.data_root} has {len(self.train_set)} train and {len(self.val_set)} "
                             f"val samples; training in {fewest} process(es) needs at least {fewest} of each "
                             "(raise data.samples or the split fractions)")
        self.callbacks = list(callbacks)
        self.display = TrainingDisplay(t.epochs, quiet=quiet or not self.dist.is_main,
                                       log=run.append_log if self.dist.is_main else None)
        self.epoch = self.step = 0  # epochs finished, optimiser steps into the next one
        self.sums = EpochSums()
        self.best_iou, self.best_epoch, self.since_best = -math.inf, 0, 0
        self.threshold = 0.5
        self.saved_at: Optional[str] = None  # where the run was when last.pt was written, once it is
        self.writer = None  # a tensorboard SummaryWriter while fit() runs, when tensorboard is installed
        if state is not None:
            self._load_state(state)
        # The training steps run through ``net`` (DDP when several processes); ``model`` stays bare.
        self.net = distributed.wrap(self.model, self.device, self.dist, t.sync_batchnorm)
        self._boundary = self._mark()
        self._consistent = True

    def _load_init(self) -> Optional[str]:
        """``train.init``'s weights put into the fresh model (before the weight average copies it),
        and the line that says where they came from."""
        if self.cfg.init is None:
            return None
        payload = fitting_weights(self.cfg.init, self.model, "train.init")
        self.model.load_state_dict(payload["model"])
        score = payload.get("val_iou")  # best.pt's; last.pt keeps it under "best"
        return (f"weights from {self.cfg.init}: pipeline '{payload['pipeline'].get('name', '?')}'"
                + (f", epoch {payload['epoch']}" if "epoch" in payload else "")
                + (f", val IoU {score:.4f}" if isinstance(score, float) else ""))

    # Checkpoints ------------------------------------------------------------------------

    @property
    def kept(self) -> torch.nn.Module:
        """The weights the run validates and keeps: the average where there is one."""
        return self.average.model if self.average is not None else self.model

    def _mark(self) -> Boundary:
        buffers = {k: v.detach().clone() for k, v in self.model.named_buffers()}
        rng = rng_state()
        ranks = distributed.all_gather(rng, self.dist) if self.dist.active else None
        return Boundary(self.epoch, self.step, self.sums.to_dict(), rng, buffers, ranks)

    def _state(self, b: Boundary) -> dict[str, Any]:
        """What last.pt holds: everything a resume needs to go on as if never stopped."""
        return {
            "epoch": b.epoch, "step": b.step, "sums": b.sums, "rng": b.rng,
            "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "best": {"val_iou": self.best_iou, "epoch": self.best_epoch, "since": self.since_best},
            "threshold": self.threshold, "threshold_source": "val-raw",
            "data_root": str(self.data_root),
            "world_size": self.dist.world, **({"rank_rng": b.rank_rng} if b.rank_rng else {}),
            # The checkpoint's model is the average; the weights that train on are kept beside it.
            **({"trained_model": self.model.state_dict(), "average_updates": self.average.updates}
               if self.average is not None else {}),
        }

    def _save_last(self) -> None:
        if self.dist.is_main:
            self._refuse_non_finite_weights()
            save_checkpoint(self.run.last, spec=self.spec, model=self.kept, **self._state(self._boundary))
            self.saved_at = _position(self._boundary.epoch, self._boundary.step)

    def _save_best(self) -> None:
        """best.pt holds what evaluation and reconstruction read, no optimiser state: a third of last.pt."""
        if self.dist.is_main:
            self._refuse_non_finite_weights()
            save_checkpoint(self.run.best, spec=self.spec, model=self.kept, epoch=self.best_epoch,
                            val_iou=self.best_iou, threshold=self.threshold, threshold_source="val-raw",
                            data_root=str(self.data_root))

    def _load_state(self, state: dict) -> None:
        if self.optimizer is None or "optimizer" not in state:
            raise CheckpointError(f"{self.run.last} holds no training state to resume: "
                                  "its pipeline has nothing to train")
        saved_world = state.get("world_size", 1)
        if state.get("step", 0) and saved_world != self.dist.world:
            raise CheckpointError(
                f"{self.run.last} was saved mid-epoch by {saved_world} process(es), and its step counts their "
                f"global batches; resume it with --nproc {saved_world} (from an epoch boundary any number will do)"
            )
        try:
            if self.average is not None:
                self.model.load_state_dict(state["trained_model"])
                self.average.model.load_state_dict(state["model"])
                self.average.updates = state["average_updates"]
            else:
                self.model.load_state_dict(state["model"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.scaler.load_state_dict(state["scaler"])
            self.epoch, self.step = state["epoch"], state["step"]
            self.sums = EpochSums(**state["sums"])
            best = state["best"]
            self.best_iou, self.best_epoch, self.since_best = best["val_iou"], best["epoch"], best["since"]
            self.best_epoch += counts_from_zero(state)
            self.threshold = state["threshold"]
            self.saved_at = _position(self.epoch, self.step)
        except (KeyError, RuntimeError, ValueError) as e:
            raise CheckpointError(f"{self.run.last} does not hold a resumable training state: {e}") from e
        ranks = state.get("rank_rng")
        if ranks and len(ranks) == self.dist.world:
            set_rng_state(ranks[self.dist.rank])
        else:
            set_rng_state(state["rng"])
            distributed.seed_rank(self.cfg.seed + self.epoch, self.dist)

    # The loop ---------------------------------------------------------------------------

    def fit(self) -> TrainResult:
        if self.optimizer is None:
            return self._without_training()
        t = self.cfg
        if self.dist.is_main:
            self.writer, note = _optional_tensorboard(self.run)
            self.display.print(precision_note(t, self.device))
            self.display.print(note)
            if self.started_from:
                self.display.print(self.started_from)
        stopped = "finished"
        try:
            while self.epoch < t.epochs:
                # Checked first, so a run resumed from the epoch that ran out of patience stops too.
                if t.early_stopping_patience and self.since_best >= t.early_stopping_patience:
                    stopped = "early stopping"
                    self.display.print(f"early stopping: no better val IoU for {self.since_best} epochs")
                    break
                raise_if_stopped()
                self._epoch()
        except KeyboardInterrupt as e:
            self.display.close()
            raise self._interrupted() from e
        except OSError:  # a full disk, say: the message names the file; this line says how to go on
            self.display.close()
            self.display.print(f"the run stopped: once that is fixed, go on with: {self._go_on()}", always=True)
            raise
        finally:
            self.display.close()
            if self.writer is not None:
                self.writer.close()
        self._store_val_threshold()
        return TrainResult(self.run, self.epoch, self.best_epoch, self.best_iou, self.threshold, stopped)

    def _without_training(self) -> TrainResult:
        """A model with no trainable parameter: validated once and checkpointed as it is (epoch 0)."""
        val = self._validate()
        self.best_iou, self.threshold = val["val_iou"], val["val_threshold"]
        self._save_best()
        if self.dist.is_main:
            save_checkpoint(self.run.last, spec=self.spec, model=self.model, epoch=0, threshold=self.threshold,
                            threshold_source="val-raw")
        self._store_val_threshold()
        return TrainResult(self.run, 0, 0, self.best_iou, self.threshold, "nothing to train")

    def _store_val_threshold(self) -> None:
        """Choose the threshold of best.pt on val, after post-processing, and store it there.

        The model is left holding the best weights. Rank 0's job alone, on the whole val split.
        """
        if not self.dist.is_main or self.spec.eval.threshold != "val" or not self.run.best.is_file():
            return
        self.model.load_state_dict(read_checkpoint(self.run.best)["model"])
        self.threshold, sweep = val_threshold(self.model, self.spec, self.data_root, self.device)
        update_checkpoint(
            self.run.best,
            threshold=self.threshold,
            threshold_source="val",
            val_sweep={str(k): v for k, v in sweep.items()},
            val_sweep_of=list(self.spec.eval.sweep),
            val_symmetries=self.spec.eval.symmetries,
        )

    def _global_batch(self) -> int:
        return self.cfg.batch_size * self.dist.world

    def _batches_per_epoch(self) -> int:
        t = self.cfg
        n, size = len(self.train_set), self._global_batch()
        # A ragged last batch of one would break batch norm; it joins the next epoch's order instead.
        batches = n // size if n >= size else 1
        return min(batches, t.max_steps_per_epoch or batches)

    def _epoch(self) -> None:
        t, device = self.cfg, self.device
        n_batches = self._batches_per_epoch()
        windows = math.ceil(n_batches / t.accumulation_steps)
        size = self._global_batch()
        loader = make_loader(
            self.train_set,
            t.batch_size,
            self.spec.data.num_workers,
            seed=t.seed,
            epoch=self.epoch,
            shuffle=True,
            start=self.step * t.accumulation_steps * size,
            drop_last=len(self.train_set) >= size,
            rank=self.dist.rank,
            world=self.dist.world,
            pin_memory=device.type == "cuda",
        )
        self.display.start_epoch(self.epoch + 1, windows, done=self.step)
        start = time.perf_counter()
        self.model.train()
        batches = iter(loader)
        for window in range(self.step, windows):
            raise_if_stopped()
            first = window * t.accumulation_steps
            size = min(t.accumulation_steps, n_batches - first)
            for i in range(size):
                with distributed.grad_sync(self.net, sync=i == size - 1):
                    self._train_batch(batches, size)
            self._consistent = False
            self._optimizer_step()
            self.step = window + 1
            self._boundary, self._consistent = self._mark(), True
            self.display.step(self.step, self.sums.loss / self.sums.batches, self.sums.samples)
            self._notify("step")
        del batches, loader  # the workers end here: a stop that comes meanwhile waits for the next check
        raise_if_stopped()
        train_seconds = time.perf_counter() - start

        val = self._validate()
        self._consistent = False
        record = self._record(val, train_seconds)
        self.scheduler.step()
        improved = record["val_iou"] > self.best_iou
        if improved:
            self.best_iou, self.best_epoch, self.since_best = record["val_iou"], record["epoch"], 0
            self.threshold = record["val_threshold"]
        else:
            self.since_best += 1
        # Logged before the checkpoints: a resume drops lines of epochs its checkpoint has not seen.
        self._log(record)
        if not math.isfinite(record["val_loss"]):
            raise NonFiniteLoss(f"the val loss became {record['val_loss']} after epoch {record['epoch']}; training "
                                f"stopped before saving it, and {self._last_good()}. {_REMEDY}")
        self.epoch, self.step, self.sums = self.epoch + 1, 0, EpochSums()
        self._boundary, self._consistent = self._mark(), True
        # best.pt first: last.pt's rename is the moment the epoch counts, and a resume from the
        # one before redoes the epoch and writes the same best.pt again.
        if improved:
            self._save_best()
        self._save_last()
        free_cached_memory(device)
        self.display.end_epoch(record, self.best_iou)
        self._notify("epoch")

    def _train_batch(self, batches, window_size: int) -> None:
        t0 = time.perf_counter()
        batch = to_device(next(batches), self.device)
        t1 = time.perf_counter()
        total, terms = self._loss(forward(self.net, batch, training_precision(self.cfg, self.device)), batch["voxels"])
        value, terms, samples = self._across_ranks(total, terms, len(batch["ids"]))
        t2 = time.perf_counter()
        if not math.isfinite(value):
            self._non_finite(value, terms)
        self.scaler.scale(total / window_size).backward()
        _sync(self.device)
        t3 = time.perf_counter()
        self.sums.add(value, terms, samples, (t1 - t0, t2 - t1, t3 - t2))

    def _loss(self, out, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The pipeline's loss plus the fuser's own terms (if any), and every term for the logs."""
        total, terms = self.loss_fn.breakdown(out.logits, target)
        for name, term in self.model.auxiliary_losses(out, target).items():
            total, terms[name] = total + term, term.detach()
        return total, terms

    def _across_ranks(self, total: torch.Tensor, terms: dict[str, torch.Tensor], samples: int):
        """The batch's loss and terms as floats, averaged over the processes, and its samples summed.

        One sync per batch: the loss is checked and logged anyway. Shared by all processes, so a
        non-finite loss on any one stops them all (one left behind would wait in the gradient
        all-reduce for ever) and every process keeps the same sums.
        """
        if not self.dist.active:
            return float(total.detach()), terms, samples
        values = torch.stack([total.detach().float(), *(v.detach().float() for v in terms.values())]).tolist()
        summed = distributed.all_sum(values + [samples], self.device, self.dist)
        world = self.dist.world
        return float(summed[0]) / world, dict(zip(terms, summed[1:-1] / world)), int(summed[-1])

    def _optimizer_step(self) -> None:
        if self.cfg.grad_clip:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        if self.average is not None:
            self.average.update(self.model)

    def _last_good(self) -> str:
        if self.saved_at is None:
            return "no checkpoint was written yet"
        return f"{self.run.last} holds the last good state ({self.saved_at})"

    def _non_finite(self, value: float, terms: dict[str, torch.Tensor]) -> None:
        detail = ", ".join(f"{k}={float(v):.4g}" for k, v in terms.items())
        raise NonFiniteLoss(
            f"the loss became {value} at epoch {self.epoch + 1}, step {self.step + 1} ({detail}); training stopped "
            f"and {self._last_good()}. {_REMEDY}"
        )

    def _refuse_non_finite_weights(self) -> None:
        bad = [name for name, t in self.kept.state_dict().items() if t.is_floating_point() and not t.isfinite().all()]
        if bad:
            raise NonFiniteLoss(
                f"{len(bad)} weight tensor(s) of the model are not finite (the first: {bad[0]}) "
                f"{_position(self._boundary.epoch, self._boundary.step)}; they were not saved, and "
                f"{self._last_good()}. {_REMEDY}"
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
        # Each process validates every world-th sample; the sums below are then all-reduced.
        loader = make_loader(self.val_set, e.batch_size, self.spec.data.num_workers, rank=self.dist.rank,
                             world=self.dist.world, spread=self.spec.data.val_views)
        for batch, probs, out in predict(self.kept, loader, training_precision(self.cfg, self.device)):
            total, parts = self._loss(out, batch["voxels"])
            loss, batches = loss + float(total), batches + 1
            for name, value in parts.items():
                terms[name] = terms.get(name, 0.0) + float(value)
            gt = batch["voxels"].cpu().numpy() > 0.5
            sweep.update(probs, gt)
            for th in thresholds:
                confusion[th] += confusion_matrix(binarize(probs, th), gt)
        if self.dist.active:
            loss, terms, batches, ious, confusion = self._val_across_ranks(loss, terms, batches, sweep, confusion)
        else:
            ious = sweep.compute()
        best = choose_threshold(ious)
        return {
            "val_loss": loss / batches,
            "val_terms": {k: v / batches for k, v in terms.items()},
            "val_iou": ious[best],
            "val_accuracy": classification_scores(confusion[best])["accuracy"],
            "val_threshold": best,
            "time_val": time.perf_counter() - start,
        }

    def _val_across_ranks(
        self,
        loss: float,
        terms: dict[str, float],
        batches: int,
        sweep: ThresholdSweep,
        confusion: dict[float, np.ndarray],
    ):
        """The validation sums of all processes: the per-sample IoU means come back as sums over
        each process's samples, so the result is the mean over the whole split."""
        n = len(range(self.dist.rank, len(self.val_set), self.dist.world))
        ious = sweep.compute()
        thresholds = list(confusion)
        flat = [loss, batches, n, *terms.values(), *(ious[th] * n for th in thresholds)] + [
            c for th in thresholds for c in confusion[th].ravel()
        ]
        s = distributed.all_sum(flat, self.device, self.dist)
        k, m = len(terms), len(thresholds)
        loss, batches, total = s[0], int(s[1]), s[2]
        terms = dict(zip(terms, s[3 : 3 + k]))
        ious = {th: float(v / total) for th, v in zip(thresholds, s[3 + k : 3 + k + m])}
        cells = s[3 + k + m :].astype(np.int64).reshape(m, 2, 2)
        return float(loss), terms, batches, ious, dict(zip(thresholds, cells))

    def _record(self, val: dict[str, Any], train_seconds: float) -> dict[str, Any]:
        s = self.sums
        return {
            "epoch": self.epoch + 1,
            "loss": s.loss / s.batches,
            "terms": {k: v / s.batches for k, v in s.terms.items()},
            **val,
            "lr": self.optimizer.param_groups[0]["lr"],
            "samples_per_s": s.samples / max(train_seconds, 1e-9),
            "time_data": s.seconds["data"],
            "time_forward": s.seconds["forward"],
            "time_backward": s.seconds["backward"],
            "seconds": train_seconds + val["time_val"],
        }

    def _log(self, record: dict[str, Any]) -> None:
        if not self.dist.is_main:
            return
        self.run.append_metrics(record)
        writer = self.writer
        if writer is None:
            return
        scalars = {
            "train/loss": record["loss"],
            "val/loss": record["val_loss"],
            "val/iou": record["val_iou"],
            "val/accuracy": record["val_accuracy"],
            "lr": record["lr"],
        }
        scalars.update({f"train/{k}": v for k, v in record["terms"].items()})
        for key, value in scalars.items():
            writer.add_scalar(key, value, record["epoch"])

    def _notify(self, event: str) -> None:
        for callback in self.callbacks:
            callback(event, self)

    def _go_on(self) -> str:
        """The command that continues this run from what is on disk."""
        if self.saved_at is not None:
            return f"recon train --resume {self.run.root}"
        return f"recon train {self.run.pipeline} --out {self.run.root}"

    def _interrupted(self) -> Interrupted:
        if self._consistent:
            b = self._boundary
            # Back to the boundary: the batch-norm statistics of the dropped batches are undone.
            with torch.no_grad():
                for name, buf in self.model.named_buffers():
                    buf.copy_(b.buffers[name])
            self._save_last()
            message = f"interrupted: saved {self.run.last} {self.saved_at}"
        else:
            message = f"interrupted during an optimiser step; {self.run.last} keeps the state before it"
        message += f". {'Resume' if self.saved_at else 'Start it again'} with: {self._go_on()}"
        if self.dist.is_main:
            self.display.print(message, always=True)  # even when quiet: the user must know how to go on
        return Interrupted(message)


def start(
    spec: PipelineSpec,
    data_root: Path,
    out: Optional[str | Path] = None,
    *,
    quiet: bool = False,
    callbacks: Sequence[Callback] = (),
) -> Trainer:
    """A trainer for a fresh run in ``out`` (default ``runs/<pipeline>-<time>``)."""

    def new_folder() -> tuple[Path, list[str]]:
        run = RunFolder.new(out, spec.name)
        cleared = run.clear_unfinished()
        run.write_pipeline(dump_pipeline(spec))
        return run.root, cleared

    # Rank 0 names the folder: the processes' clocks may disagree on the second in the default name.
    root, cleared = distributed.main_first(new_folder, distributed.setup(spec.train.device))
    trainer = Trainer(spec, data_root, RunFolder(root), quiet=quiet, callbacks=callbacks)
    if cleared:
        trainer.display.print(f"{root} held a run stopped before its first checkpoint: started again from nothing "
                              f"(removed {', '.join(cleared)})")
    return trainer


def resume(
    run_dir: str | Path, data_root: Path | None = None, *, quiet: bool = False, callbacks: Sequence[Callback] = ()
) -> Trainer:
    """A trainer that continues the run in ``run_dir`` from its ``last.pt``, as if never stopped, on
    its dataset (or ``data_root``), checked against the run's pipeline as `recon run` checks it."""
    from ..run.datasets import dataset_root, ensure_dataset

    run = RunFolder.existing(run_dir, need="last")
    state = read_checkpoint(run.last)
    spec = stored_pipeline(state, run.last)
    dist = distributed.setup(spec.train.device)
    root = Path(data_root) if data_root is not None else Path(state.get("data_root") or dataset_root(spec))
    root = distributed.main_first(lambda: ensure_dataset(spec, root, progress=not quiet), dist)
    if dist.is_main:
        run.remove_temporary()
        run.keep_metrics_through(state["epoch"])
    return Trainer(spec, root, run, state=state, quiet=quiet, callbacks=callbacks)
