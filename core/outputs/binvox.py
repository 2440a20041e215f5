"""Reading and writing ``.binvox`` voxel files, as the binvox tool writes them.

Format (docs/conventions.md, "Binary voxel files")::

    #binvox 1
    dim D D D
    translate tx ty tz
    scale s
    data
    <(value, count) byte pairs, value 0 or 1, count 1..255>

The runs cover the ``D^3`` voxels with x slowest, then z, then y fastest (flat index
``x*D*D + z*D + y``); in memory the grid is ``[x, y, z]``. Only cubic grids are supported:
for ``dim`` values that differ, readers in the field disagree on which one is which axis, so
such a file is refused rather than guessed. ``translate`` and ``scale`` (where the voxelised
model sat in its own coordinates) are carried through unchanged; a header without them reads
as ``(0, 0, 0)`` and ``1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Union

import numpy as np

from ..contracts.errors import DataError, ShapeError

PathLike = Union[str, Path]

_MAX_RUN = 255


@dataclass(frozen=True)
class Binvox:
    """A binvox file's content: ``voxels`` bool ``[x, y, z]`` and the header's values."""

    voxels: np.ndarray
    dims: tuple[int, int, int]
    translate: tuple[float, float, float]
    scale: float


def _parse_header(path: Path, lines: list[bytes]) -> tuple[tuple[int, int, int], tuple[float, ...], float]:
    fields: dict[str, list[str]] = {}
    for raw in lines:
        key, *values = raw.decode("ascii", errors="replace").split()
        if key not in ("dim", "translate", "scale"):
            raise DataError(f"{path}: unknown binvox header line {raw!r}; expected dim, translate, scale")
        fields[key] = values
    if "dim" not in fields:
        raise DataError(f"{path}: binvox header has no 'dim' line")
    try:
        dims = tuple(int(v) for v in fields["dim"])
        translate = tuple(float(v) for v in fields.get("translate", ("0", "0", "0")))
        scale = float(fields.get("scale", ("1",))[0])
    except (ValueError, IndexError) as e:
        raise DataError(f"{path}: unreadable binvox header value ({e})") from e
    if len(dims) != 3 or len(translate) != 3:
        raise DataError(f"{path}: binvox 'dim' and 'translate' need 3 values, got {dims} and {translate}")
    if len(set(dims)) != 1 or dims[0] < 1:
        raise DataError(f"{path}: binvox dims {dims} are not cubic; only D D D grids are supported")
    return dims, translate, scale  # type: ignore[return-value]


def read_binvox(path: PathLike) -> Binvox:
    """Read a ``.binvox`` file; a file that is not a valid one raises :class:`DataError`."""
    path = Path(path)
    try:
        content = path.read_bytes()
    except OSError as e:
        raise DataError(f"{path}: cannot read binvox file ({e.strerror or e})") from e
    marker = content.find(b"\ndata\n")
    if not content.startswith(b"#binvox") or marker < 0:
        raise DataError(f"{path}: not a binvox file (expected '#binvox 1' and a 'data' line)")
    first, *header = content[:marker].split(b"\n")
    if first.split()[1:] != [b"1"]:
        raise DataError(f"{path}: unsupported binvox version line {first!r}; expected '#binvox 1'")
    dims, translate, scale = _parse_header(path, [line for line in header if line.strip()])

    runs = np.frombuffer(content, dtype=np.uint8, offset=marker + len(b"\ndata\n"))
    if len(runs) % 2:
        raise DataError(f"{path}: binvox data is truncated (an odd number of bytes, {len(runs)})")
    values, counts = runs[0::2], runs[1::2]
    if (counts == 0).any():
        raise DataError(f"{path}: binvox data has a run of length 0 (counts must be 1..255)")
    if (values > 1).any():
        raise DataError(f"{path}: binvox data has voxel values other than 0 and 1")
    total, expected = int(counts.sum(dtype=np.int64)), dims[0] ** 3
    if total != expected:
        problem = "truncated" if total < expected else "too long"
        raise DataError(f"{path}: binvox data is {problem}: runs cover {total} voxels, dims {dims} need {expected}")
    xzy = np.repeat(values.astype(bool), counts).reshape(dims)
    return Binvox(np.ascontiguousarray(xzy.transpose(0, 2, 1)), dims, translate, scale)


def _run_length_encode(flat: np.ndarray) -> bytes:
    """(value, count) byte pairs of a flat bool array, runs split at 255."""
    starts = np.flatnonzero(np.concatenate(([True], flat[1:] != flat[:-1])))
    lengths = np.diff(np.append(starts, len(flat)))
    chunks = -(-lengths // _MAX_RUN)  # ceil: a run longer than 255 becomes several pairs
    counts = np.full(int(chunks.sum()), _MAX_RUN, dtype=np.int64)
    last_chunk = np.cumsum(chunks) - 1
    counts[last_chunk] = lengths - _MAX_RUN * (chunks - 1)
    pairs = np.empty((len(counts), 2), dtype=np.uint8)
    pairs[:, 0] = np.repeat(flat[starts], chunks)
    pairs[:, 1] = counts
    return pairs.tobytes()


def write_binvox(path: PathLike, voxels, translate=(0.0, 0.0, 0.0), scale: float = 1.0) -> None:
    """Write a cubic bool grid ``[x, y, z]`` as a ``.binvox`` file."""
    grid = np.asarray(voxels)
    if grid.ndim != 3 or len(set(grid.shape)) != 1 or grid.shape[0] < 1:
        raise ShapeError(f"binvox needs a cubic grid [D, D, D]; got shape {grid.shape}")
    translate = tuple(float(v) for v in translate)
    if len(translate) != 3:
        raise ValueError(f"translate needs 3 values, got {translate}")
    d = grid.shape[0]
    header = f"#binvox 1\ndim {d} {d} {d}\ntranslate {' '.join(map(repr, translate))}\nscale {float(scale)!r}\ndata\n"
    flat = grid.astype(bool).transpose(0, 2, 1).ravel()
    Path(path).write_bytes(header.encode("ascii") + _run_length_encode(flat))
