"""The synthetic multi-view dataset: eight shape kinds, five rendered views, solid voxels, points.

Sample ``i`` depends only on ``(seed, i)`` and the settings, so samples are generated in any
order by any number of processes, a rerun only writes what is missing, and the same settings
give the same bytes.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from pydantic import ValidationError
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeRemainingColumn
from rich.text import Text

from ..config.data import DataSpec, RigSpec
from ..contracts.errors import PipelineError
from . import layout
from .points import sample_surface, surface_mesh
from .pose import random_pose, rest_on_layer
from .render import random_appearance, render_camera, render_view
from .rigs import rig_cameras
from .shapes import random_shape
from .split import stratified_split
from .voxelize import voxelize

GENERATOR = "recon.synthetic"
# Bump when the same settings would give different samples: a rerun then rewrites them all.
GENERATOR_VERSION = "1.0"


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

    @classmethod
    def of(cls, spec: DataSpec) -> "Settings":
        # A rig renders its own views (all of them); the five views are rendered as data.views names them.
        views = spec.rig.view_names() or tuple(spec.views)
        return cls(spec.seed, spec.resolution, spec.image_size, views, tuple(spec.kinds),
                   spec.pose, spec.points, spec.voxelizer, spec.rig)

    def to_json(self) -> dict:
        out = {"generator": GENERATOR, "version": GENERATOR_VERSION, "seed": self.seed,
               "resolution": self.resolution, "image_size": self.image_size, "views": list(self.views),
               "kinds": list(self.kinds), "pose": self.pose, "points": self.points,
               "voxelizer": self.voxelizer}
        # The five views' samples stay byte-identical to those made before rigs existed.
        return out if self.rig.type == "orthographic5" else {**out, "rig": self.rig.model_dump(mode="json")}

    def kind_of(self, index: int) -> str:
        return self.kinds[index % len(self.kinds)]


def _rounded(x):
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_rounded(v) for v in x]
    return round(float(x), 6)


def generate_sample(settings: Settings, index: int) -> layout.Sample:
    """Sample ``index`` in memory."""
    rng = np.random.default_rng([settings.seed, index])
    kind = settings.kind_of(index)
    shape = random_shape(kind, rng)
    mesh = surface_mesh(shape)
    pose = random_pose(rng, settings.pose, mesh[0])
    if settings.pose != "any":
        pose = rest_on_layer(pose, mesh[0], settings.resolution)
    look = random_appearance(rng)
    images, masks = {}, {}
    cameras = rig_cameras(settings.rig, settings.views, settings.image_size, settings.seed, index)
    for view in settings.views:
        if cameras is None:
            images[view], masks[view] = render_view(shape, pose, look, view, settings.image_size, rng)
        else:
            images[view], masks[view] = render_camera(shape, pose, look, cameras[view], rng)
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


def is_complete(root: Path, settings: Settings, index: int) -> bool:
    """Whether sample ``index`` is on disk with all its files, made with these settings."""
    folder = Path(root) / layout.SAMPLES / layout.sample_id(index)
    if not all((folder / name).is_file() for name in layout.sample_files(settings.views)):
        return False
    try:
        return layout.read_meta(root, layout.sample_id(index)).get("settings") == settings.to_json()
    except Exception:
        return False


def _write(root: Path, settings: Settings, index: int) -> int:
    layout.write_sample(root, generate_sample(settings, index))
    return index


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already; threads would only contend


class _RateColumn(ProgressColumn):
    def render(self, task) -> Text:
        return Text(f"{task.speed:.1f} samples/s" if task.speed else "- samples/s", style="progress.data.speed")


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


def generate_dataset(out: str | os.PathLike, spec: DataSpec | None = None, *, workers: int | None = None,
                     progress: bool = True, **overrides) -> Path:
    """Generate (or complete) the synthetic dataset in ``out``; return its path.

    ``spec`` gives the settings (``DataSpec()`` when None); ``overrides`` replace its fields by
    name, e.g. ``generate_dataset("data", samples=100, resolution=32)``. ``workers`` processes
    generate in parallel (default: one per CPU core; 0 or 1: in this process). Complete samples
    made with the same settings are kept, anything else is (re)written; manifest.json comes
    last, so a dataset with a manifest is complete. ``progress`` shows a progress bar and the
    samples/s at the end.
    """
    spec = resolve_spec(spec, overrides)
    settings = Settings.of(spec)
    root = Path(out)
    (root / layout.SAMPLES).mkdir(parents=True, exist_ok=True)
    layout.remove_temporaries(root)
    pending = [i for i in range(spec.samples) if not is_complete(root, settings, i)]
    workers = min(os.cpu_count() or 1, len(pending)) if workers is None else min(workers, len(pending))
    console = Console(stderr=True, quiet=not progress)
    columns = (TextColumn("generating"), BarColumn(), MofNCompleteColumn(), _RateColumn(), TimeRemainingColumn())
    start = time.perf_counter()
    with Progress(*columns, console=console, disable=not progress) as bar:
        task = bar.add_task("generate", total=spec.samples, completed=spec.samples - len(pending))
        job = partial(_write, root, settings)
        if workers <= 1:
            for i in pending:
                job(i)
                bar.advance(task)
        else:
            with multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init) as pool:
                for _ in pool.imap_unordered(job, pending):
                    bar.advance(task)
    elapsed = time.perf_counter() - start
    layout.write_manifest(root, manifest_for(spec))
    if pending:
        console.print(f"generated {len(pending)} samples in {elapsed:.1f} s "
                      f"({len(pending) / elapsed:.2f} samples/s, {max(workers, 1)} process(es)); "
                      f"{spec.samples - len(pending)} were already complete")
    else:
        console.print(f"all {spec.samples} samples were already complete")
    return root
