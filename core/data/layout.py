"""A dataset on disk, exactly as docs/conventions.md "A sample on disk".

A sample's ``meta.json`` holds the checksum of each of its other files, written last, so a
sample folder is whole exactly when its files match it; writing replaces only the files recon
wrote, and a folder's other files are the user's. Reading raises :class:`DataError` naming the
sample and the file, what is wrong and what was expected.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..contracts.errors import DataError
from ..contracts.files import read_json

MANIFEST = "manifest.json"
# Written first by a generation and removed after its manifest: what it says the folder will hold.
GENERATING = "generating.json"
SAMPLES = "samples"
VOXELS = "voxels.npy"
POINTS = "pointcloud.npy"
META = "meta.json"
TMP_PREFIX = ".tmp-"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def sample_id(index: int) -> str:
    return f"{index:06d}"


def image_file(view: str) -> str:
    return f"{view}.png"


def mask_file(view: str) -> str:
    return f"{view}_mask.png"


def sample_files(views) -> list[str]:
    return [image_file(v) for v in views] + [mask_file(v) for v in views] + [VOXELS, POINTS, META]


def dump_json(obj) -> str:
    # Sorted keys and no timestamps: the same dataset twice is the same bytes.
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


@dataclass
class Sample:
    """One sample in memory: ``images[view]`` uint8 RGB ``[H, W, 3]``, ``masks[view]`` uint8
    ``[H, W]`` (255 = object), ``voxels`` bool ``[R, R, R]``, ``points`` float32 ``[P, 3]``."""

    id: str
    images: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    voxels: np.ndarray
    points: np.ndarray
    meta: dict = field(default_factory=dict)


def _write_png(path: Path, array: np.ndarray) -> None:
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)  # cv2 writes BGR; the file holds RGB
    if not cv2.imwrite(str(path), array):
        raise DataError(f"could not write {path}")


def checksum(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_sample(root: Path, sample: Sample) -> Path:
    """Write ``sample`` into ``root/samples/<id>``; return the folder. Its ``meta.json`` lists
    the checksum of every other file, so a resumed generation can tell a sample whole.

    A new folder is written under a temporary name and renamed into place. Into an existing
    folder the files go one by one, ``meta.json`` last, replacing only the files recon wrote
    there before: whatever else the folder holds is the user's and stays."""
    samples = Path(root) / SAMPLES
    final = samples / sample.id
    tmp = samples / f"{TMP_PREFIX}{sample.id}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for view, image in sample.images.items():
        _write_png(tmp / image_file(view), image)
        _write_png(tmp / mask_file(view), sample.masks[view])
    np.save(tmp / VOXELS, np.ascontiguousarray(sample.voxels, dtype=bool))
    np.save(tmp / POINTS, np.ascontiguousarray(sample.points, dtype=np.float32))
    checksums = {p.name: checksum(p) for p in sorted(tmp.iterdir())}
    (tmp / META).write_text(dump_json({**sample.meta, "checksums": checksums}))
    if not final.is_dir() or remove_written(final):
        os.replace(tmp, final)
        return final
    for path in sorted(tmp.iterdir(), key=lambda p: p.name == META):
        os.replace(path, final / path.name)
    tmp.rmdir()
    return final


def written_files(folder: Path) -> list[str]:
    """The files of a sample folder that recon wrote: those its ``meta.json`` lists, and itself."""
    try:
        listed = json.loads((Path(folder) / META).read_text()).get("checksums", {})
    except (OSError, ValueError, AttributeError):
        return []
    # Plain names only: a meta.json that lists a path elsewhere must not make recon delete it.
    return [name for name in listed if name == Path(name).name] + [META]


def remove_written(folder: Path) -> bool:
    """Delete what recon wrote in a sample folder (``meta.json`` first, so a folder caught half
    way is not taken as whole), and the folder if nothing else is left; whether it is gone."""
    for name in sorted(written_files(folder), key=lambda n: n != META):
        (Path(folder) / name).unlink(missing_ok=True)
    try:
        Path(folder).rmdir()
        return True
    except OSError:  # it holds files of the user's
        return False


def damaged_files(root: Path, sid: str, meta: dict, names) -> list[str]:
    """Which of ``names`` in sample ``sid`` are missing or differ from the checksum its
    ``meta.json`` holds (a file with no checksum cannot be vouched for, and counts)."""
    folder = Path(root) / SAMPLES / sid
    listed = meta.get("checksums")
    listed = listed if isinstance(listed, dict) else {}
    return [n for n in names if not (folder / n).is_file() or listed.get(n) != checksum(folder / n)]


def remove_temporaries(root: Path) -> None:
    """Drop the half-written folders an interrupted run left behind."""
    samples = Path(root) / SAMPLES
    if samples.is_dir():
        for tmp in samples.glob(TMP_PREFIX + "*"):
            shutil.rmtree(tmp, ignore_errors=True)


def sample_ids(root: Path) -> list[str]:
    """Ids of the sample folders present, sorted."""
    samples = Path(root) / SAMPLES
    if not samples.is_dir():
        return []
    return sorted(p.name for p in samples.iterdir() if p.is_dir() and not p.name.startswith("."))


# Reading -----------------------------------------------------------------------------------

def _where(root: Path, sid: str, name: str) -> Path:
    return Path(root) / SAMPLES / sid / name


def _missing(path: Path, sid: str, what: str) -> DataError:
    return DataError(f"sample {sid}: {path} is missing; expected {what}")


def png_is_whole(data: bytes) -> bool:
    """Whether a PNG's chunks run whole up to its IEND chunk. libpng fills a truncated file's
    missing rows silently, so decoding alone does not tell; bytes after IEND are allowed, as in
    every PNG reader (some tools append metadata there)."""
    offset = len(PNG_SIGNATURE)
    while offset + 8 <= len(data):
        (length,) = struct.unpack_from(">I", data, offset)
        kind = data[offset + 4:offset + 8]
        offset += 12 + length  # length, type, data, CRC
        if kind == b"IEND":
            return offset <= len(data)
    return False


def read_png(root: Path, sid: str, name: str, colour: bool) -> np.ndarray:
    """An image (RGB ``[H, W, 3]``) or a mask (``[H, W]``) as uint8."""
    path = _where(root, sid, name)
    what = "an 8-bit RGB PNG" if colour else "an 8-bit greyscale PNG (255 = object, 0 = background)"
    try:
        data = path.read_bytes()
    except FileNotFoundError as e:
        raise _missing(path, sid, what) from e
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    if array is None or (data.startswith(PNG_SIGNATURE) and not png_is_whole(data)):
        raise DataError(f"sample {sid}: {path} is truncated or not an image ({len(data)} bytes); expected {what}")
    return cv2.cvtColor(array, cv2.COLOR_BGR2RGB) if colour else array


def read_npy(root: Path, sid: str, name: str, what: str) -> np.ndarray:
    path = _where(root, sid, name)
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError as e:
        raise _missing(path, sid, what) from e
    except (ValueError, OSError, EOFError) as e:
        raise DataError(f"sample {sid}: {path} is not a readable .npy file ({e}); expected {what}") from e


def read_voxels(root: Path, sid: str, resolution: int | None = None) -> np.ndarray:
    """The occupancy grid as bool ``[R, R, R]``; bool, uint8 or any number (nonzero = occupied)."""
    what = "a bool or uint8 array [R, R, R] indexed [x, y, z]"
    grid = read_npy(root, sid, VOXELS, what)
    path = _where(root, sid, VOXELS)
    if grid.ndim != 3 or len(set(grid.shape)) != 1:
        raise DataError(f"sample {sid}: {path} has shape {grid.shape}; expected {what}")
    if resolution is not None and grid.shape[0] != resolution:
        raise DataError(f"sample {sid}: {path} has resolution {grid.shape[0]}; the dataset's is {resolution}")
    if not (grid.dtype == bool or np.issubdtype(grid.dtype, np.number)):
        raise DataError(f"sample {sid}: {path} has dtype {grid.dtype}; expected {what}")
    return grid != 0


def read_points(root: Path, sid: str) -> np.ndarray:
    what = "a float array [P, 3] of world coordinates"
    points = read_npy(root, sid, POINTS, what)
    if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.floating):
        raise DataError(f"sample {sid}: {_where(root, sid, POINTS)} has shape {points.shape} "
                        f"and dtype {points.dtype}; expected {what}")
    return points.astype(np.float32, copy=False)


def read_meta(root: Path, sid: str, required: bool = False) -> dict:
    path = _where(root, sid, META)
    if not required and not path.exists():
        return {}
    return read_json(path, missing=f"{path} is missing; expected a JSON object", label=f"sample {sid}: ")


def read_sample(root: Path, sid: str, views, load_points: bool = True) -> Sample:
    images = {v: read_png(root, sid, image_file(v), colour=True) for v in views}
    masks = {v: read_png(root, sid, mask_file(v), colour=False) for v in views}
    for v in views:
        if masks[v].shape != images[v].shape[:2]:
            raise DataError(f"sample {sid}: {_where(root, sid, mask_file(v))} is {masks[v].shape[1]}x"
                            f"{masks[v].shape[0]} px; expected the size of {image_file(v)}, "
                            f"{images[v].shape[1]}x{images[v].shape[0]}")
    points = read_points(root, sid) if load_points else np.zeros((0, 3), np.float32)
    return Sample(sid, images, masks, read_voxels(root, sid), points, read_meta(root, sid))


def read_manifest(root: Path) -> dict:
    path = Path(root) / MANIFEST
    return read_json(path, missing=f"{path} is missing: {root} is not a dataset folder (expected manifest.json and "
                     "samples/<id>/ as in docs/conventions.md); generate one with `recon data generate`")


def write_manifest(root: Path, manifest: dict, name: str = MANIFEST) -> None:
    path = Path(root) / name
    tmp = path.with_name(TMP_PREFIX + name)
    tmp.write_text(dump_json(manifest))
    os.replace(tmp, path)
