"""A dataset of the user's meshes in recon's layout: ``recon data generate --meshes DIR``.

Each mesh file under DIR (mesh_files.py) is one sample: placed in the unit cube as the synthetic
generator places its shapes (its bounding box centred and its largest side made 1, then posed:
pose.py), rendered through the generator's camera rigs with its shading, backgrounds and masks
(render.py), voxelized (mesh_voxels.py) and sampled on its surface, uniformly by area (trimesh).

Sample ``i`` is the ``i``-th of the files that load, in the order of their paths, and depends
only on ``(seed, i)``, the settings and the file's bytes; so the synthetic generator's rules of
writing, resuming and overwriting hold as they are (generator.py :func:`write_dataset`). The split
is by mesh, stratified by kind.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import trimesh
from rich.console import Console
from rich.markup import escape

from ..config.data import DEFAULT_APPEARANCE, DataSpec, RigSpec
from ..contracts.cameras import view_camera
from ..contracts.errors import DataError
from . import layout
from .generator import MESH_GENERATOR, process_pool, resolve_spec, run_jobs, worker_count, write_dataset
from .mesh_files import MeshFile, Surveyed, find_mesh_files, load_mesh, survey
from .mesh_voxels import voxelize_mesh
from .pose import random_pose, rest_on_layer
from .render import render_mesh, sample_look
from .rigs import rig_cameras
from .split import stratified_split

# Bump when the same settings and files would give different samples: a rerun then rewrites them all.
MESH_VERSION = "1.0"
VOXEL_RULE = "winding; shell where open"  # mesh_voxels.py


@dataclass(frozen=True)
class MeshSettings:
    """What a mesh sample depends on, besides its index and its file."""

    seed: int
    resolution: int
    image_size: int
    views: tuple[str, ...]
    pose: str
    points: int
    rig: RigSpec
    appearance: str = DEFAULT_APPEARANCE

    @classmethod
    def of(cls, spec: DataSpec) -> "MeshSettings":
        views = spec.rig.view_names() or tuple(spec.views)
        return cls(spec.seed, spec.resolution, spec.image_size, views, spec.pose, spec.points, spec.rig,
                   spec.appearance)

    def to_json(self) -> dict:
        out = {"generator": MESH_GENERATOR, "version": MESH_VERSION, "seed": self.seed,
                "resolution": self.resolution, "image_size": self.image_size, "views": list(self.views),
                "pose": self.pose, "points": self.points, "voxelizer": VOXEL_RULE,
                "rig": self.rig.model_dump(mode="json")}
        # The shaded samples stay byte-identical to those made before appearances existed.
        return out if self.appearance == DEFAULT_APPEARANCE else {**out, "appearance": self.appearance}


@dataclass(frozen=True)
class MeshJob:
    index: int
    file: MeshFile


def local_frame(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The vertices in the frame the generator's shapes are made in: the bounding box centred on the
    origin, its largest side 1; with that box's centre and largest side in the file's units."""
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    centre, side = (low + high) / 2, float((high - low).max())
    return (vertices - centre) / side, centre, side


def _rounded(values) -> list[float]:
    return [round(float(v), 6) for v in np.ravel(values)]


def generate_mesh_sample(settings: MeshSettings, folder: Path, job: MeshJob) -> layout.Sample:
    """Sample ``job.index`` in memory: the mesh of ``folder / job.file.name``."""
    mesh = load_mesh(folder / job.file.name)
    rng = np.random.default_rng([settings.seed, job.index])
    local, centre, side = local_frame(mesh.vertices)
    pose = random_pose(rng, settings.pose, local)
    if settings.pose != "any":
        pose = rest_on_layer(pose, local, settings.resolution)
    size = settings.image_size
    look, grounds = sample_look(rng, settings.appearance, settings.seed, job.index, len(settings.views), size)
    cameras = rig_cameras(settings.rig, settings.views, size, settings.seed, job.index)
    world = pose.to_world(local)
    triangles = world[mesh.faces]
    images, masks = {}, {}
    for view, ground in zip(settings.views, grounds):
        camera = cameras[view] if cameras is not None else view_camera(view, size)
        images[view], masks[view] = render_mesh(triangles, mesh.closed, pose, look, camera, ground)
    voxels, rule = voxelize_mesh(world, mesh.faces, settings.resolution, mesh.closed)
    surface = trimesh.Trimesh(world, mesh.faces, process=False)
    points = trimesh.sample.sample_surface(surface, settings.points, seed=rng)[0].astype(np.float32)
    sid = layout.sample_id(job.index)
    meta = {
        "id": sid, "index": job.index, "seed": settings.seed, "kind": job.file.kind, "source": source_json(job.file),
        "frame": {"centre": _rounded(centre), "side": round(side, 9)}, "faces": len(mesh.faces), "voxels": rule,
        "rotation": _rounded(pose.quaternion), "scale": round(pose.scale, 6),
        "translation": _rounded(pose.translation), "background": look.background, **look.to_json(),
        "settings": settings.to_json(),
    }
    if cameras is not None:
        meta["cameras"] = {view: camera.to_json() for view, camera in cameras.items()}
    return layout.Sample(sid, images, masks, voxels, points, meta)


def source_json(file: MeshFile) -> dict:
    """What a sample's meta.json says of its mesh file (and what a resumed run checks it against)."""
    return {"file": file.name, "sha256": file.sha256}


def mesh_manifest(settings: MeshSettings, spec: DataSpec, usable: list[Surveyed], skipped: list[Surveyed]) -> dict:
    ids = [layout.sample_id(i) for i in range(len(usable))]
    kind_of = {sid: s.file.kind for sid, s in zip(ids, usable)}
    kinds = sorted(set(kind_of.values()))
    return {
        **settings.to_json(), "samples": len(usable), "kinds": kinds,
        "counts": {k: sum(1 for v in kind_of.values() if v == k) for k in kinds},
        "split": stratified_split(kind_of, spec.split.model_dump(), spec.seed),
        "sources": {sid: s.file.to_json() for sid, s in zip(ids, usable)},
        "fallback": [sid for sid, s in zip(ids, usable) if not s.closed],
        "skipped": {s.file.name: s.skipped for s in skipped},
    }


def generate_mesh_dataset(out: str | os.PathLike, meshes: str | os.PathLike, spec: DataSpec | None = None, *,
                          workers: int | None = None, progress: bool = True, overwrite: bool = False,
                          **overrides) -> Path:
    """Make (or complete) the dataset of the meshes under ``meshes`` in ``out``; return its path.

    ``spec`` and ``overrides`` give the settings as for :func:`.generator.generate_dataset` (of
    them, the meshes use seed, resolution, image_size, views, rig, pose, points and split), and
    ``out`` is claimed, resumed or replaced by its rules. Files that do not load, or hold no faces,
    are skipped, each named with its reason (the manifest's ``skipped``); a folder with no mesh, or
    none that loads, is refused."""
    spec = resolve_spec(spec, overrides)
    settings = MeshSettings.of(spec)
    folder = Path(meshes).resolve()
    paths = find_mesh_files(folder)
    console = Console(stderr=True, quiet=not progress, highlight=False)
    # One pool for both passes: starting worker processes costs seconds.
    workers = worker_count(workers, len(paths))
    with process_pool(workers) as pool:
        surveyed = sorted(run_jobs(partial(survey, folder), paths, pool, console, "reading", "meshes"),
                          key=lambda s: s.file.name)
        usable = [s for s in surveyed if s.skipped is None]
        skipped = [s for s in surveyed if s.skipped is not None]
        for s in skipped:
            console.print(f"[yellow]skipped[/yellow] {escape(s.file.name)}: {escape(s.skipped)}")
        if not usable:
            raise DataError(f"none of the {len(paths)} mesh files under {folder} holds a mesh recon can use: "
                            + "; ".join(f"{s.file.name}: {s.skipped}" for s in skipped))
        wanted = mesh_manifest(settings, spec, usable, skipped)
        jobs = [MeshJob(i, s.file) for i, s in enumerate(usable)]
        made_with = settings.to_json()
        root = write_dataset(Path(out), wanted, jobs, partial(generate_mesh_sample, settings, folder),
                             lambda i: {"settings": made_with, "source": source_json(jobs[i].file)}, settings.views,
                             workers=workers, progress=progress, overwrite=overwrite, pool=pool)
    console.print(f"{len(usable)} meshes, {len(wanted['fallback'])} of them open or broken (voxelized as their "
                  f"shell, filled where it closes); {len(skipped)} file(s) skipped")
    return root
