"""The view geometry of docs/conventions.md, in one place.

Every part of recon that relates an image to the voxel grid (the generator's masks, `recon data
check`, the visual hull, the lifting fuser) goes through this module, so a perspective camera can
later be added here without touching its users.

A grid is indexed ``[i, j, k] = [x, y, z]``. For an orthographic view, an image ``A[row, col]``
and the grid are related by a permutation of axes and a flip of some of them: ``A[row, col,
depth]`` is the grid seen from the camera, with depth 0 the slice nearest to the camera.
"""

from __future__ import annotations

import functools
import itertools
import re
from dataclasses import dataclass
from typing import Iterable, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

VIEW_NAMES: tuple[str, ...] = ("front", "left", "right", "back", "top")

X, Y, Z = 0, 1, 2


@dataclass(frozen=True)
class OrthoView:
    """An orthographic camera: which world axis (and sign) each image axis runs along."""

    name: str
    col_axis: int
    col_sign: int
    row_axis: int
    row_sign: int
    depth_axis: int
    depth_sign: int  # the viewing direction along depth_axis

    @property
    def axes(self) -> tuple[int, int, int]:
        return (self.row_axis, self.col_axis, self.depth_axis)

    @property
    def signs(self) -> tuple[int, int, int]:
        return (self.row_sign, self.col_sign, self.depth_sign)


# The table of docs/conventions.md ("The five views"); rows run top to bottom.
VIEWS: dict[str, OrthoView] = {
    "front": OrthoView("front", col_axis=X, col_sign=+1, row_axis=Z, row_sign=-1, depth_axis=Y, depth_sign=+1),
    "back": OrthoView("back", col_axis=X, col_sign=-1, row_axis=Z, row_sign=-1, depth_axis=Y, depth_sign=-1),
    "left": OrthoView("left", col_axis=Y, col_sign=-1, row_axis=Z, row_sign=-1, depth_axis=X, depth_sign=+1),
    "right": OrthoView("right", col_axis=Y, col_sign=+1, row_axis=Z, row_sign=-1, depth_axis=X, depth_sign=-1),
    "top": OrthoView("top", col_axis=X, col_sign=+1, row_axis=Y, row_sign=-1, depth_axis=Z, depth_sign=-1),
}


class ViewError(ValueError):
    """A view name or a set of views that the geometry cannot serve."""


# A dataset's own views, whose cameras are not in the table above but travel with the batch (a
# source's ``cameras``), are named ``<source>_<index>``: R2N2's are ``r2n2_00``, ``r2n2_01``, ...
# A stage that needs the table (the lifting fuser, the visual hull) refuses them by name.
DATASET_VIEW = re.compile(r"[a-z][a-z0-9]*_[0-9]+")


def is_dataset_view(name: str) -> bool:
    return DATASET_VIEW.fullmatch(name) is not None


def without_camera(views: Iterable[str]) -> list[str]:
    """The views that the table above has no camera for (a dataset's own, say)."""
    return [v for v in views if v not in VIEWS]


def no_camera_message(views: Sequence[str]) -> str:
    """What a stage that lifts along the table's cameras says of ``views`` (:func:`without_camera`)."""
    return (f"view(s) {', '.join(views)} have no camera in the geometry's table (it knows {', '.join(VIEW_NAMES)}); "
            "lifting needs known cameras, and a dataset's perspective cameras (R2N2's) are not supported yet: "
            "use a pooled encoder with view_attention for such views")


def check_views(names: Iterable[str]) -> tuple[str, ...]:
    """Validate view names: known (or a dataset's own), at least one, no duplicates. Returns them as a tuple."""
    names = tuple(names)
    if not names:
        raise ViewError("no views given; expected some of: " + ", ".join(VIEW_NAMES))
    unknown = [n for n in names if n not in VIEWS and not is_dataset_view(n)]
    if unknown:
        raise ViewError(f"unknown view {unknown[0]!r}; known views: {', '.join(VIEW_NAMES)}, "
                        "or a dataset's own views named <source>_<index> (r2n2_00, ...)")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ViewError(f"view {dup[0]!r} is given more than once")
    return names


def _flip(a, dims: Sequence[int]):
    if not dims:
        return a
    if isinstance(a, np.ndarray):
        return np.flip(a, axis=tuple(dims))
    return a.flip(dims=tuple(dims))


def _permute(a, order: Sequence[int]):
    if isinstance(a, np.ndarray):
        return np.transpose(a, order)
    return a.permute(*order)


def grid_to_camera(volume, view: str):
    """Reorder the last three axes of a grid ``[..., X, Y, Z]`` to ``[..., row, col, depth]``.

    Works on numpy arrays and torch tensors; returns a view where possible (no copy).
    """
    v = VIEWS[view]
    lead = volume.ndim - 3
    order = list(range(lead)) + [lead + a for a in v.axes]
    out = _permute(volume, order)
    return _flip(out, [lead + d for d, s in enumerate(v.signs) if s < 0])


def camera_to_grid(volume, view: str):
    """The inverse of :func:`grid_to_camera`: ``[..., row, col, depth]`` to ``[..., X, Y, Z]``."""
    v = VIEWS[view]
    lead = volume.ndim - 3
    return _camera_axes_to_grid(_flip(volume, [lead + d for d, s in enumerate(v.signs) if s < 0]), view)


def _camera_axes_to_grid(volume, view: str):
    """``[..., row, col, depth]`` permuted to ``[..., X, Y, Z]``, without the flips."""
    lead = volume.ndim - 3
    inverse = np.argsort(VIEWS[view].axes)
    return _permute(volume, list(range(lead)) + [lead + int(a) for a in inverse])


def _turn_image(a, op: tuple[bool, bool, bool]):
    """``a[..., H, W]`` transposed, then flipped along rows, then along columns, as ``op`` says."""
    transpose, rows, cols = op
    if transpose:
        a = np.swapaxes(a, -1, -2) if isinstance(a, np.ndarray) else a.transpose(-1, -2)
    return _flip(a, [d for d, f in ((a.ndim - 2, rows), (a.ndim - 1, cols)) if f])


@dataclass(frozen=True)
class Symmetry:
    """A rotation or reflection of the cube (a signed permutation of the world axes) that maps a
    set of views onto itself: the turned object's view ``i`` is the original's view ``sources[i]``,
    its image turned by ``image_ops[i]`` (:func:`view_symmetries` finds them)."""

    axes: tuple[int, int, int]  # the turned object's axis a is the original's axis axes[a] ...
    signs: tuple[int, int, int]  # ... times signs[a]
    sources: tuple[int, ...] = ()
    image_ops: tuple[tuple[bool, bool, bool], ...] = ()

    def grid(self, volume):
        """Grids ``[..., R, R, R]`` (numpy or torch) turned: the object's voxels where the turn puts them."""
        lead = volume.ndim - 3
        turned = _permute(volume, list(range(lead)) + [lead + a for a in self.axes])
        return _flip(turned, [lead + a for a in range(3) if self.signs[a] < 0])

    def ungrid(self, volume):
        """The inverse of :meth:`grid`: grids of the turned object back in the original's frame."""
        lead = volume.ndim - 3
        unflipped = _flip(volume, [lead + a for a in range(3) if self.signs[a] < 0])
        return _permute(unflipped, list(range(lead)) + [lead + self.axes.index(a) for a in range(3)])

    def points(self, points: np.ndarray) -> np.ndarray:
        """World points ``[P, 3]`` turned (the cube is centred at the origin)."""
        return points[:, list(self.axes)] * np.asarray(self.signs, dtype=points.dtype)

    def views(self, images):
        """Per-view images ``[V, ..., H, W]`` (numpy or torch, in the set's order) as the turned object's views."""
        turned = [_turn_image(images[src], op) for src, op in zip(self.sources, self.image_ops)]
        return np.stack(turned) if isinstance(images, np.ndarray) else torch.stack(turned)

    @property
    def matrix(self) -> np.ndarray:
        """The turn as the ``[3, 3]`` matrix ``Q`` of world points: a point ``p`` goes to ``Q p``."""
        q = np.zeros((3, 3))
        q[range(3), self.axes] = self.signs
        return q

    @property
    def mirrors(self) -> bool:
        """Whether the turn is a reflection (``det Q = -1``), which no camera's rotation can follow."""
        return bool(np.linalg.det(self.matrix) < 0)


# The 8 turns of the cube that keep up (+z) up, the symmetries of the square about z (four
# rotations, four mirrors), the identity first.
UPRIGHT_TURNS = tuple(Symmetry(axes, signs) for axes in ((0, 1, 2), (1, 0, 2))
                      for signs in itertools.product((1, -1), (1, -1), (1,)))


@functools.cache
def view_symmetries(views: tuple[str, ...]) -> tuple[Symmetry, ...]:
    """Every turn of the cube that keeps up (+z) up and under which the views ``views`` see the
    turned object as some of them saw the original (each from the same side, so each pixel sees
    the same surface point), the identity first: for the five views, the 8 symmetries of the
    square about z; for the front view alone, the identity and the mirror in x.

    A scene turned so is another scene of the same kind, seen by the same cameras (a mirrored one
    is lit by the mirrored light), so the views, the grid and the points can be turned together
    with no rendering. Up stays up because scenes are not symmetric in it: the generator lights
    from above and stands unposed shapes upright. Found by trying the 8 such turns on an irregular
    grid, in the views' own camera frames, so this holds for any table of orthographic cameras.
    """
    views = check_views(views)
    unknown = without_camera(views)
    if unknown:
        raise ViewError(f"view {unknown[0]!r} has no camera in the geometry's table, so no turn of the cube is known "
                        f"to map it onto a view; the table knows {', '.join(VIEW_NAMES)}")
    probe = np.random.default_rng(0).random((5, 5, 5)) > 0.5  # no symmetry of its own: one match per view
    cameras = [np.moveaxis(grid_to_camera(probe, u), -1, 0) for u in views]  # [depth, row, col]
    found = []  # the identity is the first turn tried, and it always matches
    for turn in UPRIGHT_TURNS:
        turned = turn.grid(probe)
        matches = []
        for v in views:
            seen = np.moveaxis(grid_to_camera(turned, v), -1, 0)
            matches.append(next(((i, op) for i, camera in enumerate(cameras)
                                 for op in itertools.product((False, True), repeat=3)
                                 if np.array_equal(_turn_image(camera, op), seen)), None))
        if all(matches):
            found.append(Symmetry(turn.axes, turn.signs, tuple(i for i, _ in matches), tuple(op for _, op in matches)))
    return tuple(found)


def project_mask(voxels: np.ndarray, view: str) -> np.ndarray:
    """The silhouette ``[R, R]`` (bool, row 0 at the top) of a grid ``[R, R, R]`` seen from ``view``."""
    return np.ascontiguousarray(grid_to_camera(np.asarray(voxels, dtype=bool), view).any(axis=-1))


def extrude(mask: np.ndarray, view: str, depth: int | None = None) -> np.ndarray:
    """The grid ``[R, R, R]`` (bool) of all voxels whose projection in ``view`` falls in ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    rows, cols = mask.shape
    if rows != cols:
        raise ViewError(f"a mask to extrude must be square at the grid resolution, got {mask.shape}")
    camera = np.broadcast_to(mask[:, :, None], (rows, cols, depth or rows))
    return np.ascontiguousarray(camera_to_grid(camera, view))


def resize_mask(mask: np.ndarray, resolution: int) -> np.ndarray:
    """Resample an image mask (any dtype, nonzero = object) to ``resolution`` x ``resolution``.

    A pixel of the result is set where more than half of the area it covers is object.
    """
    import cv2

    m = (np.asarray(mask) > 0).astype(np.float32)
    if m.shape == (resolution, resolution):
        return m > 0.5
    area = cv2.resize(m, (resolution, resolution), interpolation=cv2.INTER_AREA)
    return area > 0.5


def visual_hull(masks: dict[str, np.ndarray], resolution: int) -> np.ndarray:
    """Intersection of the extrusions of the given masks (any image size) at ``resolution``."""
    check_views(masks)
    hull = np.ones((resolution,) * 3, dtype=bool)
    for view, mask in masks.items():
        hull &= extrude(resize_mask(mask, resolution), view)
    return hull


def voxel_centres(resolution: int) -> np.ndarray:
    """World coordinates ``[R, R, R, 3]`` of the voxel centres: ``(idx + 0.5) / R - 0.5``."""
    c = (np.arange(resolution, dtype=np.float64) + 0.5) / resolution - 0.5
    return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1)


def world_to_image(points: np.ndarray, view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthographic projection of world points ``[..., 3]`` into ``view``.

    Returns ``(u, v, depth)``: ``u`` along the columns and ``v`` along the rows, both in
    ``[-1, 1]`` over the cube's extent (the convention of ``torch.nn.functional.grid_sample``
    with ``align_corners=False``), and the depth from the camera in ``[-1, 1]`` (-1 nearest).
    """
    v = VIEWS[view]
    p = np.asarray(points)
    u = 2.0 * v.col_sign * p[..., v.col_axis]
    r = 2.0 * v.row_sign * p[..., v.row_axis]
    d = 2.0 * v.depth_sign * p[..., v.depth_axis]
    return u, r, d


def sampling_grid(view: str, resolution: int) -> np.ndarray:
    """Where each voxel centre of an ``R^3`` grid falls in ``view``'s image: ``[R, R, R, 2]``.

    The last axis is ``(u, v)`` (column, row) as ``torch.nn.functional.grid_sample`` reads it
    with ``align_corners=False``, so a map of any size is sampled in the right place; at a map of
    ``R x R`` pixels and a power-of-two ``R`` the points are exactly the pixel centres. A
    perspective camera changes this function (its ``(u, v)`` then varies along depth) and
    :func:`lift`, which would then sample these points rather than broadcast a resampled map.
    """
    u, v, _ = world_to_image(voxel_centres(resolution), view)
    return np.stack([u, v], axis=-1)


def lift(maps: torch.Tensor, view: str, resolution: int, mode: str = "bilinear") -> torch.Tensor:
    """Extrude maps ``[..., C, h, w]`` seen from ``view`` into grids ``[..., C, R, R, R]``.

    Each voxel takes the map's value where its centre projects: the points of
    :func:`sampling_grid`, sampled as ``grid_sample`` samples them (``align_corners=False``, border
    padding). For the table's orthographic cameras those points are the pixel centres of an
    ``R x R`` image, so this resamples the map to ``R x R`` and broadcasts it along depth: the
    result is a strided view of the resampled map, with no ``R^3`` copy, and its gradient a sum
    along depth. A perspective camera would sample its own points here, and the lifting fuser
    would not change.
    """
    maps = resample_maps(maps, resolution, mode)
    # The image's flips done on the map: a flip of the broadcast volume would copy all R^3 voxels
    # (PyTorch has no negative strides), and along depth, where the volume is constant, it is none.
    v, lead = VIEWS[view], maps.ndim - 2
    maps = _flip(maps, [lead + d for d, s in enumerate(v.signs[:2]) if s < 0])
    return _camera_axes_to_grid(maps[..., None].expand(*maps.shape, resolution), view)


def resample_maps(maps: torch.Tensor, resolution: int, mode: str = "bilinear") -> torch.Tensor:
    """Maps ``[..., h, w]`` at the pixel centres of an ``R x R`` image (as :func:`lift` samples)."""
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"lift samples 'bilinear' or 'nearest', got {mode!r}")
    r = resolution
    if maps.shape[-2:] == (r, r):
        return maps
    lead = maps.shape[:-2]
    flat = maps.reshape(-1, 1, *maps.shape[-2:])
    # nearest-exact picks the pixel whose centre is nearest, as grid_sample's nearest does.
    resampled = F.interpolate(flat, size=(r, r), mode="bilinear" if mode == "bilinear" else "nearest-exact",
                              align_corners=False if mode == "bilinear" else None)
    return resampled.reshape(*lead, r, r)


def ray_depths(resolution: int, device=None) -> torch.Tensor:
    """Depth of the voxel centres along any view's ray, ``[R]`` in ``(0, 1)``: 0 at the cube's face
    nearest the camera, 1 at the far face (camera axes as :func:`grid_to_camera` orders them)."""
    return (torch.arange(resolution, device=device, dtype=torch.float32) + 0.5) / resolution


def ray_intervals(voxels: torch.Tensor, view: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each of ``view``'s rays enters and leaves grids ``[..., R, R, R]`` (nonzero = occupied).

    Returns ``(hit, near, far)``, each ``[..., R, R]`` in the view's image layout: whether the ray
    meets an occupied voxel, and the depths (as :func:`ray_depths` measures them) of the first
    occupied voxel's near face and of the last one's far face; 0 where the ray hits nothing.
    The grid between them along each ray is :func:`interval_volume`'s; for a convex object the
    intersection of its five views' intervals is the object itself.
    """
    camera = grid_to_camera(voxels != 0, view)
    r = camera.shape[-1]
    # Each occupied voxel scored by its distance from the ray's far end (or near end), the
    # largest score read off with amax: 6x faster than argmax, which is not vectorised for bytes.
    kind = torch.uint8 if r < 256 else torch.int32
    steps = torch.arange(1, r + 1, device=camera.device, dtype=kind)
    end = (camera * steps).amax(dim=-1).float()  # one past the last occupied voxel; 0 on a miss
    hit = end > 0
    first = r - (camera * steps.flip(0)).amax(dim=-1).float()
    near = torch.where(hit, first / r, 0.0)
    far = torch.where(hit, end / r, 0.0)
    return hit, near, far


def opposite_view(view: str, views: Sequence[str]) -> Optional[str]:
    """The view among ``views`` that looks along ``view``'s axis from the other side, if any: its
    rays are ``view``'s reversed, so it sees the surface where they leave the object."""
    v = VIEWS[view]
    return next((u for u in views if u in VIEWS and VIEWS[u].depth_axis == v.depth_axis
                 and VIEWS[u].depth_sign == -v.depth_sign), None)


def as_seen_from(maps: torch.Tensor, view: str, other: str) -> torch.Tensor:
    """Maps ``[..., R, R]`` on ``view``'s rays in the image layout of ``other``, which looks along the
    same axis (either way): each of ``other``'s pixels takes the value of the ray through it."""
    if VIEWS[other].depth_axis != VIEWS[view].depth_axis:
        raise ViewError(f"views {view!r} and {other!r} look along different axes, so they share no rays")
    # Constant along the shared axis, so any depth slice of the other camera is the map.
    return grid_to_camera(lift(maps, view, maps.shape[-1]), other)[..., 0]


def hull_intervals(hits: torch.Tensor, views: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each view's rays enter and leave the visual hull of silhouettes ``hits`` ``[..., V, R, R]``
    (bool, one per name in ``views``, at the pixels of an ``R^3`` grid's views).

    Returns ``(hit, near, far)``, each ``[..., V, R, R]``, as :func:`ray_intervals` gives them for
    the hull. Along a view's rays the hull is set by the other views alone: it bounds where the
    object can lie in depth, which that view's own image cannot tell.
    """
    r = hits.shape[-1]
    hull = None
    for i, view in enumerate(views):
        extruded = lift(hits[..., i, :, :], view, r)  # already at the grid's pixels: a strided extrusion
        hull = extruded if hull is None else hull & extruded
    rays = [ray_intervals(hull, view) for view in views]
    return tuple(torch.stack([ray[k] for ray in rays], dim=-3) for k in range(3))


def interval_volume(hit: torch.Tensor, near: torch.Tensor, far: torch.Tensor, view: str,
                    sharpness: Optional[float] = None) -> torch.Tensor:
    """The grid ``[..., R, R, R]`` occupied along each of ``view``'s rays between ``near`` and ``far``.

    ``hit``, ``near`` and ``far`` are ``[..., R, R]`` maps in the view's image layout, as
    :func:`ray_intervals` gives them. Without ``sharpness`` the result is the exact indicator
    (``hit`` and ``near <= depth <= far`` at the voxel centres); with it, a soft one, differentiable
    in all three: ``hit * sigmoid(s (depth - near)) * sigmoid(s (far - depth))``, with ``s`` the
    sharpness per voxel (``s = sharpness * R``), ``hit`` then a probability.
    """
    r = near.shape[-1]
    t = ray_depths(r, near.device)
    n, f = near[..., None], far[..., None]
    if sharpness is None:
        inside = hit[..., None].bool() & (t >= n) & (t <= f)
    else:
        s = sharpness * r
        inside = hit[..., None] * torch.sigmoid(s * (t - n)) * torch.sigmoid(s * (f - t))
    return camera_to_grid(inside, view)
