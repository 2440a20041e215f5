"""``recon data check``: what is wrong with which sample of a dataset folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..contracts.cameras import Camera, cameras_tensor
from ..contracts.errors import DataError
from ..contracts.geometry import VIEW_NAMES, VIEWS, ViewError, check_views, project_mask, resize_mask
from ..contracts.lifting import march
from . import layout
from .split import SPLITS

MIN_IOU = 0.85  # a flipped or swapped view scores far lower; coarse grids (32^3) score above it


@dataclass(frozen=True)
class Problem:
    sample: str | None  # None: the dataset as a whole
    file: str | None
    message: str

    def __str__(self) -> str:
        where = " ".join(x for x in (f"sample {self.sample}" if self.sample else None, self.file) if x)
        return f"{where}: {self.message}" if where else self.message


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def _check_manifest(root: Path) -> tuple[dict, list[Problem]]:
    try:
        manifest = layout.read_manifest(root)
    except DataError as e:
        return {}, [Problem(None, layout.MANIFEST, str(e))]
    problems = []
    splits = manifest.get("split")
    if not isinstance(splits, dict):
        problems.append(Problem(None, layout.MANIFEST, "no 'split' object {train: [ids], val: [ids], test: [ids]}"))
        return manifest, problems
    present = layout.sample_ids(root)
    seen: dict[str, str] = {}
    for name in SPLITS:
        if name not in splits:
            problems.append(Problem(None, layout.MANIFEST, f"split has no '{name}' list"))
    for name, ids in splits.items():
        for sid in map(str, ids):
            if sid in seen:
                problems.append(Problem(sid, layout.MANIFEST, f"is in both the {seen[sid]} and the {name} split"))
            seen[sid] = name
            if sid not in present:
                problems.append(Problem(sid, layout.MANIFEST, f"is in the {name} split but samples/{sid}/ is missing"))
    problems += [Problem(sid, None, f"samples/{sid}/ is in no split of {layout.MANIFEST} (left by another dataset?)")
                 for sid in present if sid not in seen]
    if (root / layout.GENERATING).is_file():
        problems.append(Problem(None, layout.GENERATING, "a generation into this folder did not finish; "
                                "run `recon data generate` again with its settings to complete it"))
    return manifest, problems


def _check_provenance(root: Path, sid: str, manifest: dict, views, reported: set) -> list[Problem]:
    """A generated sample made with other settings than its manifest's, or whose files changed
    since they were written (their checksums in meta.json) though they read well (files in
    ``reported`` have a problem said already)."""
    try:
        meta = layout.read_meta(root, sid)
    except DataError:
        return []  # check_sample reports it
    problems = []
    made_with = meta.get("settings")
    if isinstance(made_with, dict) and manifest.get("generator") == made_with.get("generator"):
        other = [k for k, v in made_with.items() if manifest.get(k) != v]
        if other:
            problems.append(Problem(sid, layout.META, "was generated with other settings than manifest.json's: "
                                    + ", ".join(f"{k} {made_with[k]} (manifest: {manifest.get(k)})" for k in other)))
    if "checksums" in meta:
        folder = root / layout.SAMPLES / sid
        present = [n for n in layout.sample_files(views)
                   if n != layout.META and n not in reported and (folder / n).is_file()]
        problems += [Problem(sid, name, "differs from its checksum in meta.json: changed since it was written")
                     for name in layout.damaged_files(root, sid, meta, present)]
    return problems


def check_sample(root: Path, sid: str, views, resolution: int | None, min_iou: float = MIN_IOU) -> list[Problem]:
    """Problems of one sample: missing or unreadable files, sizes, dtypes, masks vs voxels."""
    problems: list[Problem] = []

    def attempt(name: str, read):
        try:
            return read()
        except DataError as e:
            problems.append(Problem(sid, name, str(e)))
            return None

    images = {v: attempt(layout.image_file(v), lambda v=v: layout.read_png(root, sid, layout.image_file(v), True))
              for v in views}
    masks = {v: attempt(layout.mask_file(v), lambda v=v: layout.read_png(root, sid, layout.mask_file(v), False))
             for v in views}
    voxels = attempt(layout.VOXELS, lambda: layout.read_voxels(root, sid, resolution))
    attempt(layout.POINTS, lambda: layout.read_points(root, sid))
    meta = attempt(layout.META, lambda: layout.read_meta(root, sid, required=True)) or {}
    cameras = meta.get("cameras") if isinstance(meta.get("cameras"), dict) else {}
    sizes = {im.shape[:2] for im in images.values() if im is not None}
    if len(sizes) > 1:
        problems.append(Problem(sid, None, f"views differ in size: {sorted(sizes)}"))
    for v in views:
        image, mask = images[v], masks[v]
        if mask is None:
            continue
        name = layout.mask_file(v)
        if image is not None and mask.shape != image.shape[:2]:
            problems.append(Problem(sid, name, f"is {mask.shape[1]}x{mask.shape[0]} px; "
                                               f"{layout.image_file(v)} is {image.shape[1]}x{image.shape[0]}"))
            continue
        stray = np.count_nonzero((mask != 0) & (mask != 255))
        if stray:
            problems.append(Problem(sid, name, f"has {stray} pixels neither 0 nor 255"))
        if voxels is None:
            continue
        if v in cameras:
            camera = attempt(layout.META, lambda v=v: Camera.from_json(cameras[v], f"meta.json cameras.{v}"))
            if camera is None:
                continue
            if (camera.width, camera.height) != (mask.shape[1], mask.shape[0]):
                problems.append(Problem(sid, layout.META, f"cameras.{v} is {camera.width}x{camera.height} px; "
                                                          f"{name} is {mask.shape[1]}x{mask.shape[0]}"))
                continue
            iou = _iou(mask != 0, seen_through(voxels, camera))
            # Compared at the image's pixels, where a coarse grid's blocky silhouette differs from
            # the smooth mask in a band about a voxel wide: measured on the r2n2 rig, the lowest of
            # 96 views scored 0.82 at 16^3 and 0.86 at 32^3, a wrong camera far less.
            floor = min_iou - 1.5 / voxels.shape[0]
        elif v in VIEWS:
            iou, floor = _iou(resize_mask(mask, voxels.shape[0]), project_mask(voxels, v)), min_iou
        else:
            problems.append(Problem(sid, layout.META, f"view {v!r} has no camera (no cameras.{v}, and it is not one "
                                                      "of the conventions' five views)"))
            continue
        if iou < floor:
            problems.append(Problem(sid, name, f"disagrees with the projection of voxels.npy "
                                               f"(IoU {iou:.3f} < {floor:.3g}): a wrong view, camera, axis or flip?"))
    return problems


def seen_through(voxels: np.ndarray, camera: Camera) -> np.ndarray:
    """The silhouette ``[H, W]`` (bool) of a grid seen through ``camera``: the rays that meet an occupied voxel."""
    volume = torch.from_numpy(np.ascontiguousarray(voxels, dtype=bool))[None]
    hit, _, _ = march(volume, cameras_tensor([camera]), camera.height, camera.width)
    return hit[0].numpy()


def check_dataset(root: str | Path, min_iou: float = MIN_IOU) -> list[Problem]:
    """Every problem found in the dataset folder ``root`` (empty: it is sound)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root} is not a folder; expected a dataset folder with manifest.json and samples/")
    manifest, problems = _check_manifest(root)
    try:
        views = check_views(manifest.get("views") or VIEW_NAMES)
    except ViewError as e:
        problems.append(Problem(None, layout.MANIFEST, f"views: {e}"))
        views = VIEW_NAMES
    resolution = manifest.get("resolution")
    resolution = resolution if isinstance(resolution, int) else None
    ids = layout.sample_ids(root)
    if not ids:
        problems.append(Problem(None, layout.SAMPLES, "no sample folders"))
    splits = manifest.get("split")
    if isinstance(splits, dict):  # a folder in no split is said once, above, and is not the dataset's to check
        listed = {str(sid) for members in splits.values() if isinstance(members, list) for sid in members}
        ids = [sid for sid in ids if sid in listed]
    for sid in ids:
        found = check_sample(root, sid, views, resolution, min_iou)
        problems += found + _check_provenance(root, sid, manifest, views, {p.file for p in found})
    return problems
