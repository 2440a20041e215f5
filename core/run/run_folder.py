"""The folder of one training run and what lives in it (docs/runs.md).

```
RUN/
  pipeline.yaml          the resolved pipeline, every parameter spelled out (written first)
  metrics.jsonl          one JSON line per finished epoch, epochs numbered from 1
  metrics.csv            the same numbers as a table
  train.log              what the terminal showed, with the time of each line
  checkpoints/best.pt    the weights with the best validation IoU: what evaluate and reconstruct read
  checkpoints/last.pt    the whole training state after the last finished epoch: what --resume reads
  tensorboard/           scalars, when tensorboard is installed (pip install 'recon[tensorboard]')
  report.json, report.html, predictions.npz   written by `recon evaluate`
```

The order of the writes makes every moment of a run resumable or restartable: each file is
written whole (:mod:`.files`), an epoch's metrics line and ``best.pt`` come before ``last.pt``,
and the rename of ``last.pt`` is the moment its epoch counts. A folder with ``pipeline.yaml`` but
no ``last.pt`` is a run stopped before its first checkpoint, and starts again from nothing.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

from ..config.loader import key_paths
from ..contracts.errors import CheckpointError
from .files import json_safe, naming, temporary, write_text_atomically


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
    def metrics_csv(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def train_log(self) -> Path:
        return self.root / "train.log"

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

    @property
    def unfinished(self) -> bool:
        """A run that recon started (its pipeline.yaml is written first) and that never saved last.pt."""
        return self.pipeline.is_file() and not self.last.exists()

    @classmethod
    def new(cls, out: Optional[str | os.PathLike], pipeline_name: str) -> "RunFolder":
        """A folder for a fresh run: ``out``, or ``runs/<pipeline>-<date>-<time>``; never one that holds a
        run with a checkpoint. One stopped before its first checkpoint is taken: see :meth:`clear_unfinished`."""
        root = Path(out) if out else Path("runs") / f"{pipeline_name}-{time.strftime('%Y%m%d-%H%M%S')}"
        run = cls(root)
        if run.last.exists():
            raise CheckpointError(
                f"{root} already holds a training run; continue it with --resume {root}, "
                "or choose another folder with --out"
            )
        if run.metrics.exists() and not run.pipeline.exists():
            raise CheckpointError(
                f"{root} holds a metrics.jsonl but no pipeline.yaml: it is not a run folder recon wrote; "
                "choose another folder with --out"
            )
        root.mkdir(parents=True, exist_ok=True)
        return run

    def clear_unfinished(self) -> list[str]:
        """Remove what a run stopped before its first checkpoint left (the files recon writes there,
        nothing else; train.log goes on), so it starts again from nothing. Returns what was removed."""
        removed = self.remove_temporary()
        if not self.unfinished:
            return removed
        for path in (self.metrics, self.metrics_csv, self.best):
            if path.exists():
                path.unlink()
                removed.append(str(path.relative_to(self.root)))
        if self.tensorboard.is_dir():
            shutil.rmtree(self.tensorboard)
            removed.append(self.tensorboard.name + "/")
        return removed

    def remove_temporary(self) -> list[str]:
        """Remove the temporary files of writes that never finished (a kill -9 in the middle of one),
        the random ``.NAME.*.tmp`` names of earlier versions' checkpoints too."""
        stale = [temporary(p) for p in (self.pipeline, self.metrics, self.metrics_csv, self.last, self.best)]
        stale += [p for name in ("last.pt", "best.pt") for p in self.last.parent.glob(f".{name}.*.tmp")]
        removed = []
        for path in stale:
            if path.exists():
                path.unlink()
                removed.append(str(path.relative_to(self.root)))
        return removed

    @classmethod
    def existing(cls, path: str | os.PathLike, need: str = "last") -> "RunFolder":
        """An existing run folder that has the checkpoint ``need`` (``last`` or ``best``)."""
        run = cls(Path(path))
        if not run.root.is_dir():
            raise CheckpointError(f"run folder {run.root} does not exist")
        ckpt = getattr(run, need)
        if ckpt.is_file():
            return run
        if run.unfinished:
            raise CheckpointError(
                f"{run.root} holds a run stopped before its first checkpoint ({ckpt.relative_to(run.root)} is "
                f"missing): there is nothing to resume; start it again with `recon train {run.pipeline} "
                f"--out {run.root}`"
            )
        raise CheckpointError(
            f"{run.root} is not a training run: {ckpt.relative_to(run.root)} is missing "
            "(a run folder is what `recon train --out RUN` writes)"
        )

    def write_pipeline(self, text: str) -> None:
        write_text_atomically(self.pipeline, text)

    def append_log(self, line: str) -> None:
        with naming(self.train_log), self.train_log.open("a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')}  {line}\n")

    def read_metrics(self) -> list[dict[str, Any]]:
        """The epochs' lines, numbered from 1: those of runs before checkpoint version 2 counted from 0."""
        if not self.metrics.is_file():
            return []
        records = [json.loads(line) for line in self.metrics.read_text().splitlines() if line.strip()]
        shift = 1 if records and records[0]["epoch"] == 0 else 0
        return [{**r, "epoch": r["epoch"] + shift} for r in records]

    def append_metrics(self, record: dict[str, Any]) -> None:
        """Add an epoch's line; metrics.jsonl and metrics.csv are written whole, so neither is ever half a line."""
        self._write_metrics(self.read_metrics() + [json_safe(record)])

    def keep_metrics_through(self, epoch: int) -> None:
        """Keep the lines of epochs 1 to ``epoch``: a resumed run writes the later ones again."""
        self._write_metrics([r for r in self.read_metrics() if r["epoch"] <= epoch])

    def _write_metrics(self, records: list[dict[str, Any]]) -> None:
        write_text_atomically(self.metrics, "".join(json.dumps(r, allow_nan=False) + "\n" for r in records))
        write_text_atomically(self.metrics_csv, _csv(records))


def _csv(records: list[dict[str, Any]]) -> str:
    rows = [key_paths(r) for r in records]
    columns = list(dict.fromkeys(key for row in rows for key in row))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
