"""The folder of one training run and what lives in it.

```
RUN/
  pipeline.yaml          the resolved pipeline, every parameter spelled out
  metrics.jsonl          one JSON line per finished epoch
  checkpoints/last.pt    the state after the last finished step (what --resume reads)
  checkpoints/best.pt    the weights with the best validation IoU (what evaluate reads)
  tensorboard/           scalars, when tensorboard is installed
  report.json, report.html, predictions.npz   written by `recon evaluate`
```
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from ..contracts.errors import CheckpointError


@dataclass(frozen=True)
class RunFolder:
    root: Path

    @property
    def pipeline(self) -> Path:
        return self.root / "pipeline.yaml"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

    @property
    def last(self) -> Path:
        return self.root / "checkpoints" / "last.pt"

    @property
    def best(self) -> Path:
        return self.root / "checkpoints" / "best.pt"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tensorboard"

    @property
    def report_json(self) -> Path:
        return self.root / "report.json"

    @property
    def report_html(self) -> Path:
        return self.root / "report.html"

    @property
    def predictions(self) -> Path:
        return self.root / "predictions.npz"

    @classmethod
    def new(cls, out: Optional[str | os.PathLike], pipeline_name: str) -> "RunFolder":
        """A fresh run folder: ``out``, or ``runs/<pipeline>-<date>-<time>``; never one that holds a run."""
        root = Path(out) if out else Path("runs") / f"{pipeline_name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run = cls(root)
        if run.last.exists() or run.metrics.exists():
            raise CheckpointError(
                f"{root} already holds a training run; continue it with --resume {root}, "
                "or choose another folder with --out"
            )
        root.mkdir(parents=True, exist_ok=True)
        return run

    @classmethod
    def existing(cls, path: str | os.PathLike, need: str = "last") -> "RunFolder":
        """An existing run folder that has the checkpoint ``need`` (``last`` or ``best``)."""
        run = cls(Path(path))
        if not run.root.is_dir():
            raise CheckpointError(f"run folder {run.root} does not exist")
        ckpt = getattr(run, need)
        if not ckpt.is_file():
            raise CheckpointError(
                f"{run.root} is not a training run: {ckpt.relative_to(run.root)} is missing "
                "(a run folder is what `recon train --out RUN` writes)"
            )
        return run

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics.is_file():
            return []
        return [json.loads(line) for line in self.metrics.read_text().splitlines() if line.strip()]

    def append_metrics(self, record: dict[str, Any]) -> None:
        with self.metrics.open("a") as f:
            f.write(json.dumps(record) + "\n")

    def keep_metrics_before(self, epoch: int) -> None:
        """Drop the lines of epochs from ``epoch`` on: a resumed run writes them again."""
        kept = [r for r in self.read_metrics() if r["epoch"] < epoch]
        tmp = self.metrics.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(tmp, self.metrics)
