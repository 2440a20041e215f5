"""Files that are written whole or not at all, JSON without NaN, and OS errors that name their file.

A run is resumable at every moment only if no reader ever sees half a file: each file is written
to a temporary name beside it (``.NAME.tmp``, always the same, so a stale one is recognised and
replaced), flushed to the disk and renamed over the old one in one step.
"""

from __future__ import annotations

import math
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterator

from .stops import stops_deferred


def json_safe(x: Any) -> Any:
    """JSON has no NaN or infinity: non-finite floats become null, in nested dicts and lists too."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def temporary(path: Path) -> Path:
    """Where ``path`` is written before it is renamed into place."""
    return path.with_name(f".{path.name}.tmp")


@contextmanager
def naming(path: Path) -> Iterator[None]:
    """OS errors raised inside name ``path`` when they name no file themselves (a write to an open
    file that fails for a full disk names none), so the user reads which file could not be written."""
    try:
        yield
    except OSError as e:
        if e.filename is not None:
            raise
        raise OSError(e.errno, e.strerror or str(e), str(path)) from e  # OSError(errno, ...) keeps the subclass


def write_atomically(path: Path, write: Callable[[BinaryIO], None]) -> None:
    """``write(file)`` into ``path``'s temporary file, then the rename: ``path`` is the old file or
    the new one, never a part. The temporary file does not outlive a failure that Python sees; a stop
    request waits for the write to end."""
    path = Path(path)
    tmp = temporary(path)
    try:
        with naming(path), stops_deferred():
            with open(tmp, "wb") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomically(path: Path, text: str) -> None:
    write_atomically(path, lambda f: f.write(text.encode("utf-8")))
