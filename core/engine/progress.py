"""What a person watching a training run sees.

On a terminal: a live bar per epoch (step, loss, samples/s, time left) and one summary line per
epoch. Elsewhere (a log file, CI): only the summary lines. ``quiet``: nothing. Every line printed
(quiet or not) also goes to ``log``, the run's train.log. Epochs are numbered from 1.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
        if seconds >= 3600
        else f"{seconds // 60}:{seconds % 60:02d}"
    )


class TrainingDisplay:
    def __init__(self, epochs: int, quiet: bool = False, console: Optional[Console] = None,
                 log: Optional[Callable[[str], None]] = None):
        self.console = console or Console(stderr=True, soft_wrap=True)
        self.quiet = quiet
        self.log = log
        self.epochs = epochs
        self.live = not quiet and self.console.is_terminal
        self._bar: Optional[Progress] = None
        self._task = None
        self._epoch_seconds: list[float] = []

    def print(self, message: str, always: bool = False) -> None:
        """``message`` on the console (unless quiet, or ``always``) and in the log."""
        if always or not self.quiet:
            self.console.print(message, highlight=False, markup=False)
        if self.log is not None:
            self.log(message)

    def start_epoch(self, epoch: int, steps: int, done: int = 0) -> None:
        """Epoch number ``epoch`` (from 1) begins, with ``steps`` optimiser steps, ``done`` of them already."""
        self._start = time.perf_counter()
        self._samples = 0
        self._steps, self._done = steps, done
        self._later_epochs = self.epochs - epoch
        if not self.live:
            return
        self._bar = Progress(
            TextColumn(f"epoch {epoch}/{self.epochs}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            console=self.console,
            transient=True,
        )
        self._bar.start()
        self._task = self._bar.add_task("train", total=steps, completed=done, status="")

    def step(self, step: int, loss: float, samples: int) -> None:
        self._samples += samples
        if self._bar is None:
            return
        elapsed = max(time.perf_counter() - self._start, 1e-9)
        # Time left: this epoch at its own pace, later epochs at the pace of this one.
        per_step = elapsed / max(step - self._done, 1)
        left = per_step * ((self._steps - step) + self._steps * self._later_epochs)
        self._bar.update(
            self._task,
            completed=step,
            status=(f"loss {loss:.4f}  {self._samples / elapsed:.1f} samples/s  ~{_duration(left)} left"),
        )

    def end_epoch(self, record: dict, best: float) -> None:
        self.close()
        self._epoch_seconds.append(record["seconds"])
        recent = self._epoch_seconds[-3:]
        epochs_left = self.epochs - record["epoch"]
        left = sum(recent) / len(recent) * epochs_left
        self.print(
            f"epoch {record['epoch']}/{self.epochs}  loss {record['loss']:.4f}  val loss {record['val_loss']:.4f}  "
            f"val IoU {record['val_iou']:.4f} (best {best:.4f})  lr {record['lr']:.2e}  "
            f"{record['samples_per_s']:.1f} samples/s  {record['seconds']:.0f} s"
            + (f"  ~{_duration(left)} left" if epochs_left else "")
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
