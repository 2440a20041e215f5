"""The synthetic multi-view dataset: eight shape kinds (or the procedural families, docs/shapes.md), five
rendered views, solid voxels, points.

Sample ``i`` depends only on ``(seed, i)`` and the settings, so samples are generated in any
order by any number of processes, a rerun only writes what is missing, and the same settings
give the same bytes.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing
import multiprocessing.pool
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, Iterator, Optional, Sequence

import numpy as np
from pydantic import ValidationError
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
from rich.text import Text

from ..config.data import DEFAULT_APPEARANCE, DataSpec, RigSpec
from ..contracts.errors import DataError, PipelineError
from . import layout
from .points import sample_surface, surface_mesh
from .pose import Pose, random_pose, rest_on_layer
from .render import render_camera, render_view, sample_look
from .rigs import rig_cameras
from .shapes import random_shape
from .solids import Shape
from .split import stratified_split
from .voxelize import voxelize

GENERATOR = "recon.synthetic"
MESH_GENERATOR = "recon.meshes"  # a dataset of the user's meshes (mesh_dataset.py), written by the same rules
GENERATORS = (GENERATOR, MESH_GENERATOR)
# Bump when the same settings would give different samples: a rerun then rewrites them all.
GENERATOR_VERSION = "1.0"
PARENT_POLL_S = 0.2
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


@dataclass(frozen=True)
class Settings:
    """What a sample depends on, besides its index."""

    seed: int
    resolution: int
    image_size: int
    views: tuple[str, ...]
    kinds: tuple[str, ...]
    pose: str
    points: int
    voxelizer: str
    rig: RigSpec = field(default_factory=RigSpec)
    appearance: str = DEFAULT_APPEARANCE

    @classmethod
    def of(cls, spec: DataSpec) -> "Settings":
        # A rig renders its own views (all of them); the five views are rendered as data.views names them.
        views = spec.rig.view_names() or tuple(spec.views)
        return cls(spec.seed, spec.resolution, spec.image_size, views, tuple(spec.kinds),
                   spec.pose, spec.points, spec.voxelizer, spec.rig, spec.appearance)

    def to_json(self) -> dict:
        out = {"generator": GENERATOR, "version": GENERATOR_VERSION, "seed": self.seed,
               "resolution": self.resolution, "image_size": self.image_size, "views": list(self.views),
               "kinds": list(self.kinds), "pose": self.pose, "points": self.points,
               "voxelizer": self.voxelizer}
        # The five views' shaded samples stay byte-identical to those made before rigs and appearances existed.
        if self.rig.type != "orthographic5":
            out["rig"] = self.rig.model_dump(mode="json")
        if self.appearance != DEFAULT_APPEARANCE:
            out["appearance"] = self.appearance
        return out

    def kind_of(self, index: int) -> str:
        return self.kinds[index % len(self.kinds)]


def _rounded(x):
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_rounded(v) for v in x]
    return round(float(x), 6)


def posed_shape(settings: Settings, index: int
                ) -> tuple[np.random.Generator, Shape, tuple[np.ndarray, np.ndarray], Pose]:
    """Sample ``index``'s first draws: its stream (to draw the rest from), shape, surface mesh and pose."""
    rng = np.random.default_rng([settings.seed, index])
    shape = random_shape(settings.kind_of(index), rng)
    mesh = surface_mesh(shape)
    pose = random_pose(rng, settings.pose, mesh[0])
    if settings.pose != "any":
        pose = rest_on_layer(pose, mesh[0], settings.resolution)
    return rng, shape, mesh, pose


def generate_sample(settings: Settings, index: int) -> layout.Sample:
    """Sample ``index`` in memory."""
    kind = settings.kind_of(index)
    rng, shape, mesh, pose = posed_shape(settings, index)
    look, grounds = sample_look(rng, settings.appearance, settings.seed, index, len(settings.views),
                                settings.image_size)
    images, masks = {}, {}
    cameras = rig_cameras(settings.rig, settings.views, settings.image_size, settings.seed, index)
    for view, ground in zip(settings.views, grounds):
        if cameras is None:
            images[view], masks[view] = render_view(shape, pose, look, view, ground)
        else:
            images[view], masks[view] = render_camera(shape, pose, look, cameras[view], ground)
    voxels = voxelize(settings.voxelizer, shape, pose, settings.resolution, mesh, rng)
    points = pose.to_world(sample_surface(shape, mesh, settings.points, rng)).astype(np.float32)
    meta = {
        "id": layout.sample_id(index), "index": index, "seed": settings.seed, "kind": kind,
        "params": _rounded(shape.params), "rotation": _rounded(pose.quaternion), "scale": _rounded(pose.scale),
        "translation": _rounded(pose.translation), "background": look.background, **look.to_json(),
        "settings": settings.to_json(),
    }
    if cameras is not None:
        meta["cameras"] = {view: camera.to_json() for view, camera in cameras.items()}
    return layout.Sample(layout.sample_id(index), images, masks, voxels, points, meta)


def is_complete(root: Path, expected: dict, views, index: int) -> bool:
    """Whether sample ``index`` is on disk whole, made as ``expected`` says (what its ``meta.json``
    must hold: its settings, and a mesh sample its source file): each of its files is there with
    the checksum its ``meta.json`` holds (a truncated or edited file is not)."""
    sid = layout.sample_id(index)
    try:
        meta = layout.read_meta(root, sid)
    except DataError:
        return False
    files = [name for name in layout.sample_files(views) if name != layout.META]
    return all(meta.get(k) == v for k, v in expected.items()) and not layout.damaged_files(root, sid, meta, files)


def _write(root: Path, make: Callable, item) -> None:
    layout.write_sample(root, make(item))


def _worker_init(parent: int) -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already; threads would only contend
    # A parent killed outright (kill -9) cannot stop its pool, and a worker would go on through
    # the tasks already queued to it. On Linux the kernel kills it with its parent; elsewhere it
    # stops within a poll of its parent going.
    if not _killed_with_parent():
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    if os.getppid() != parent:  # gone before the kernel was asked
        os._exit(1)


def _killed_with_parent() -> bool:
    """Asks Linux to SIGKILL this process when the thread that started it ends (prctl's
    PR_SET_PDEATHSIG; a pool starts its workers from the thread that owns it); False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


class _RateColumn(ProgressColumn):
    def __init__(self, unit: str):
        super().__init__()
        self.unit = unit

    def render(self, task) -> Text:
        return Text(f"{task.speed:.1f} {self.unit}/s" if task.speed else f"- {self.unit}/s",
                    style="progress.data.speed")


@contextmanager
def process_pool(workers: int) -> Iterator[Optional[multiprocessing.pool.Pool]]:
    """A pool of ``workers`` processes, or None for 0 or 1 (the work is then done in this process)."""
    if workers <= 1:
        yield None
        return
    with multiprocessing.get_context("spawn").Pool(workers, _worker_init, (os.getpid(),)) as pool:
        yield pool


def run_jobs(job: Callable, items: Sequence, pool: Optional[multiprocessing.pool.Pool], console: Console,
             label: str, unit: str, total: Optional[int] = None) -> Iterator:
    """``job(item)`` for each item, in the ``pool``'s processes (None: in this one), yielding the results
    as they come (in any order), under a progress bar of ``total`` (default: the items) steps, those
    not in ``items`` counted done."""
    total = len(items) if total is None else total
    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), _RateColumn(unit), TimeRemainingColumn())
    with Progress(*columns, console=console, disable=console.quiet) as bar:
        task = bar.add_task(label, total=total, completed=total - len(items))
        for result in map(job, items) if pool is None else pool.imap_unordered(job, items):
            yield result
            bar.advance(task)


def worker_count(workers: Optional[int], jobs: int) -> int:
    """``workers`` (default: one per CPU core), no more than there are jobs."""
    return min(os.cpu_count() or 1, jobs) if workers is None else min(workers, jobs)


def manifest_for(spec: DataSpec) -> dict:
    settings = Settings.of(spec)
    kind_of = {layout.sample_id(i): settings.kind_of(i) for i in range(spec.samples)}
    counts = {k: sum(1 for v in kind_of.values() if v == k) for k in settings.kinds}
    split = stratified_split(kind_of, spec.split.model_dump(), spec.seed)
    return {**settings.to_json(), "samples": spec.samples, "counts": counts, "split": split}


def resolve_spec(spec: DataSpec | None, overrides: dict) -> DataSpec:
    base = (spec or DataSpec()).model_dump()
    try:
        return DataSpec.model_validate({**base, **overrides})
    except ValidationError as e:
        lines = [f"  - data.{'.'.join(map(str, err['loc']))}: {err['msg']} (got {err.get('input')!r})"
                 for err in e.errors()]
        raise PipelineError("invalid data settings\n" + "\n".join(lines)) from e


SHOWN_DIFFERENCES = 5  # named in a refusal; the others counted


def _settings_text(pairs) -> str:
    def value(v):
        return ", ".join(map(str, v)) if isinstance(v, list) else str(v)

    return "; ".join(f"{k} {value(v)}" for k, v in pairs)


def _differing(held: dict, wanted: dict) -> list[tuple[str, object, object]]:
    """(key, held, wanted) of each setting that differs; of a mapping (the rig, a mesh dataset's sources)
    each entry that does, so that one mesh changed among thousands is named alone."""
    out = []
    for key, want in wanted.items():
        have = held.get(key)
        if key in ("counts", "split") or have == want:
            continue
        if isinstance(want, dict) and isinstance(have, (dict, type(None))):
            have = have or {}
            out += [(f"{key}.{k}", have.get(k), want.get(k)) for k in sorted(set(have) | set(want))
                    if have.get(k) != want.get(k)]
        else:
            out.append((key, have, want))
    return out


def _differences(held: dict, wanted: dict) -> str:
    """What a dataset's record (manifest or generation marker) holds that the settings asked for do not."""
    pairs = _differing(held, wanted)
    if not pairs and held.get("split") != wanted.get("split"):
        return "another train/val/test split (data.split)"
    shown = pairs[:SHOWN_DIFFERENCES]
    more = f" (and {len(pairs) - len(shown)} more)" if len(pairs) > len(shown) else ""
    return (f"{_settings_text((k, h) for k, h, _ in shown)}, where you asked for "
            f"{_settings_text((k, w) for k, _, w in shown)}{more}")


def _own_record(root: Path) -> dict | None:
    """What recon's generator says the folder holds: a generation under way or cut short (its
    marker), else a finished dataset (its manifest); None if neither is recon's."""
    for name in (layout.GENERATING, layout.MANIFEST):
        try:
            record = json.loads((root / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and record.get("generator") in GENERATORS:
            return record
    return None


def claim_folder(root: Path, wanted: dict, overwrite: bool) -> dict | None:
    """Check that ``root`` may receive the dataset ``wanted`` describes: it is missing, empty,
    or holds recon's own dataset of these settings (resumed), or of others with ``overwrite``.
    Returns what it held (None: nothing of recon's). Anything else is refused, saying what is there."""
    if root.exists() and not root.is_dir():
        raise DataError(f"{root} is a file; expected a folder for the dataset")
    entries = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
    if not entries:
        return None
    held = _own_record(root)
    if held is None:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise DataError(
            f"{root} holds {shown}, and no dataset of recon's generator (a manifest.json with generator "
            f"{' or '.join(map(repr, GENERATORS))}); recon generates only into a new or empty folder or over its own "
            "dataset, and deletes nothing else: choose another folder"
        )
    if held != wanted and not overwrite:
        state = "a dataset" if (root / layout.MANIFEST).is_file() and not (root / layout.GENERATING).is_file() \
            else "an unfinished generation"
        raise DataError(
            f"{root} holds {state} of other settings: {_differences(held, wanted)}. To replace it, add --overwrite "
            "(overwrite=True from Python; only the files recon wrote are deleted), or choose another folder"
        )
    return held


def _drop_samples_beyond(root: Path, held: dict, count: int) -> None:
    """The sample folders of the dataset replaced that the new one does not have: recon's files
    in them go, and each folder with them unless the user's files are left in it."""
    for index in range(count, int(held.get("samples", 0))):
        folder = root / layout.SAMPLES / layout.sample_id(index)
        if folder.is_dir():
            layout.remove_written(folder)


def generate_dataset(out: str | os.PathLike, spec: DataSpec | None = None, *, workers: int | None = None,
                     progress: bool = True, overwrite: bool = False, **overrides) -> Path:
    """Generate (or complete) the synthetic dataset in ``out``; return its path.

    ``spec`` gives the settings (``DataSpec()`` when None); ``overrides`` replace its fields by
    name, e.g. ``generate_dataset("data", samples=100, resolution=32)``. ``workers`` processes
    generate in parallel (default: one per CPU core; 0 or 1: in this process). ``out`` must be
    new, empty, or hold recon's own dataset: of the same settings it is completed, samples whose
    files match their checksums kept and anything else (re)written; of other settings it is
    refused, unless ``overwrite`` (then only the files recon wrote are replaced or deleted).
    generating.json comes first and manifest.json last, so a dataset with a manifest and no
    marker is complete. ``progress`` shows a progress bar and the samples/s at the end.
    """
    spec = resolve_spec(spec, overrides)
    settings = Settings.of(spec)
    made_with = {"settings": settings.to_json()}
    return write_dataset(Path(out), manifest_for(spec), range(spec.samples), partial(generate_sample, settings),
                         lambda _: made_with, settings.views, workers=workers, progress=progress, overwrite=overwrite)


def write_dataset(root: Path, wanted: dict, items: Sequence, make: Callable, expected: Callable[[int], dict],
                  views, *, workers: int | None, progress: bool, overwrite: bool,
                  pool: Optional[multiprocessing.pool.Pool] = None) -> Path:
    """Write (or complete) the dataset whose manifest is ``wanted`` into ``root``, by the rules of
    :func:`generate_dataset`: sample ``i`` is ``make(items[i])`` (``make`` and the items picklable: they
    go to the worker processes), kept where the folder holds it whole as ``expected(i)`` says. ``pool``:
    processes already started, used instead of ``workers`` new ones."""
    count = len(items)
    held = claim_folder(root, wanted, overwrite)
    root.mkdir(parents=True, exist_ok=True)
    layout.write_manifest(root, wanted, layout.GENERATING)
    if held is not None and held != wanted:
        (root / layout.MANIFEST).unlink(missing_ok=True)
        _drop_samples_beyond(root, held, count)
    (root / layout.SAMPLES).mkdir(exist_ok=True)
    layout.remove_temporaries(root)
    pending = [item for i, item in enumerate(items) if not is_complete(root, expected(i), views, i)]
    workers = worker_count(workers, len(pending))
    console = Console(stderr=True, quiet=not progress)
    start = time.perf_counter()
    with nullcontext(pool) if pool is not None else process_pool(workers) as used:
        for _ in run_jobs(partial(_write, root, make), pending, used, console, "generating", "samples", count):
            pass
    elapsed = time.perf_counter() - start
    layout.write_manifest(root, wanted)
    (root / layout.GENERATING).unlink()
    if pending:
        console.print(f"generated {len(pending)} samples in {elapsed:.1f} s "
                      f"({len(pending) / elapsed:.2f} samples/s, {max(workers, 1)} process(es)); "
                      f"{count - len(pending)} were already complete")
    else:
        console.print(f"all {count} samples were already complete")
    return root
