"""Images and grids related through any cameras, batched in torch: what the lifting fuser, the
visual hull and the rays' intervals share.

Each function takes a batch's cameras ``[B, CAMERA_DIM]`` (:mod:`.cameras`). Where every camera of
the batch is one of the conventions' five axis-aligned views (:func:`table_view`), it hands over to
the exact axis-aligned functions of :mod:`.geometry` (a lifted map is then a strided view of it,
with no ``R^3`` copy); otherwise each voxel centre is projected through its camera and the map is
sampled there (``grid_sample``, ``align_corners=False``: the map may have any size, as long as it
covers the camera's image). Depths are fractions of the unit cube's depth range seen from the
camera, 0 at its nearest corner and 1 at its farthest; for the five views that is exactly
:func:`.geometry.ray_depths`' measure.
"""

from __future__ import annotations

import functools
from typing import Optional, Sequence

import torch
import torch.nn.functional as F

from .cameras import CAMERA_DIM, cameras_tensor, depth_ranges, project, to_grid, view_camera
from .errors import ShapeError
from .geometry import VIEWS, hull_intervals, interval_volume, lift, ray_intervals, resample_maps, voxel_centres


@functools.cache
def _table_vectors() -> tuple[tuple[str, ...], torch.Tensor]:
    """The five views' cameras, normalised to an image of side 1 (what :func:`table_view` compares)."""
    names = tuple(VIEWS)
    return names, torch.stack([_normalised(cameras_tensor([view_camera(v, 1)])[0]) for v in names])


def _normalised(camera: torch.Tensor) -> torch.Tensor:
    """``[..., D]`` without what the image's size and the depth's origin change: K per unit of image side."""
    size = camera[..., 16:18]
    fx, fy = camera[..., 0:1] / size[..., 0:1], camera[..., 1:2] / size[..., 1:2]
    cx, cy = (camera[..., 2:3] + 0.5) / size[..., 0:1], (camera[..., 3:4] + 0.5) / size[..., 1:2]
    return torch.cat([fx, fy, cx, cy, camera[..., 4:15], camera[..., 18:19]], dim=-1)


def table_view(cameras: torch.Tensor) -> Optional[str]:
    """The conventions view that every camera of ``cameras`` ``[B, D]`` is (at any image size), or None."""
    names, table = _table_vectors()
    flat = _normalised(cameras.detach().reshape(-1, CAMERA_DIM).double().cpu())
    for name, reference in zip(names, table.double()):
        if torch.allclose(flat, reference.expand_as(flat), rtol=0, atol=1e-6):
            return name
    return None


def table_cameras(views: Sequence[str], size: int, batch: int) -> torch.Tensor:
    """``[B, V, D]``: the conventions' cameras of ``views`` for images of ``size`` pixels."""
    unknown = [v for v in views if v not in VIEWS]
    if unknown:
        raise ShapeError(f"view(s) {', '.join(unknown)} have no camera in the conventions' table (it knows "
                         f"{', '.join(VIEWS)}); their cameras must come with the batch (a dataset's `cameras`)")
    return cameras_tensor([view_camera(v, size) for v in views]).expand(batch, -1, -1)


@functools.lru_cache(maxsize=8)
def _centres(resolution: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    return torch.as_tensor(voxel_centres(resolution).reshape(-1, 3), dtype=dtype, device=device)


def voxel_projections(cameras: torch.Tensor, resolution: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each voxel centre of an ``R^3`` grid falls in each camera ``[B, D]``: ``grid_sample``
    coordinates ``[B, R, R*R, 2]`` and depths ``[B, R^3]`` (fractions of the cube's depth range)."""
    points = _centres(resolution, cameras.device, torch.float32)
    cams = cameras.float()
    uv, z = project(cams, points)
    near, far = depth_ranges(cams)
    depth = (z - near[:, None]) / (far - near).clamp(min=1e-9)[:, None]
    return to_grid(uv, cams).unflatten(1, (resolution, resolution * resolution)), depth


def lift_through(maps: torch.Tensor, cameras: torch.Tensor, resolution: int, mode: str = "bilinear") -> torch.Tensor:
    """Maps ``[B, C, h, w]`` seen by cameras ``[B, D]`` extruded into grids ``[B, C, R, R, R]``:
    each voxel takes the map's value where its centre projects (border padding)."""
    view = table_view(cameras)
    if view is not None:
        return lift(maps, view, resolution, mode)
    grid, _ = voxel_projections(cameras, resolution)
    sampled = F.grid_sample(maps, grid.to(maps.dtype), mode=mode, padding_mode="border", align_corners=False)
    return sampled.unflatten(-1, (resolution, resolution))


def visual_hull_through(masks: torch.Tensor, cameras: torch.Tensor, resolution: int) -> torch.Tensor:
    """The visual hull ``[B, R, R, R]`` (bool) of silhouettes ``[B, V, H, W]`` seen by cameras
    ``[B, V, D]``: the voxels whose centre falls inside every mask (each mask sampled at its
    nearest pixel)."""
    hull = None
    for i in range(masks.shape[1]):
        seen = lift_through(masks[:, i, None].float(), cameras[:, i], resolution, mode="nearest")[:, 0] > 0.5
        hull = seen if hull is None else hull & seen
    return hull


def pixel_rays(cameras: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """World rays ``[B, h*w, 3]`` (origins, unit directions) through the pixel centres of an
    ``h x w`` map covering each camera's image, row major."""
    cams = cameras.float()
    size = cams[:, 16:18]
    rows = (torch.arange(height, device=cams.device, dtype=torch.float32) + 0.5) / height
    cols = (torch.arange(width, device=cams.device, dtype=torch.float32) + 0.5) / width
    v, u = torch.meshgrid(rows, cols, indexing="ij")
    u = u.reshape(1, -1) * size[:, :1] - 0.5  # the map's pixel centres in the image's pixels
    v = v.reshape(1, -1) * size[:, 1:2] - 0.5
    x = (u - cams[:, 2:3]) / cams[:, 0:1]
    y = (v - cams[:, 3:4]) / cams[:, 1:2]
    R, t = cams[:, 4:13].unflatten(-1, (3, 3)), cams[:, 13:16]
    ortho = cams[:, 18:19] > 0.5
    local = torch.stack([x, y, torch.where(ortho, torch.zeros_like(x), torch.ones_like(x))], dim=-1)
    # camera to world: R^T (x_c - t) for points, R^T d for directions
    through = torch.einsum("bji,bnj->bni", R, local)
    centre = -torch.einsum("bji,bj->bi", R, t)[:, None]
    forward = R[:, 2][:, None].expand_as(through)
    origins = torch.where(ortho[..., None], through + centre, centre.expand_as(through))
    directions = torch.where(ortho[..., None], forward, F.normalize(through, dim=-1))
    return origins, directions


def march(volume: torch.Tensor, cameras: torch.Tensor, height: int, width: int,
          samples: Optional[int] = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each ray of an ``h x w`` map enters and leaves the occupied voxels of grids
    ``[B, R, R, R]`` (nonzero = occupied): ``(hit, near, far)``, each ``[B, h, w]``, depths as
    fractions of the cube's depth range, 0 where the ray hits nothing.

    The rays are sampled at ``samples`` points (default ``2R``) between where they enter and leave
    the cube, each voxel read at its nearest sample; near and far are half a step outside the
    first and last occupied samples, as the axis-aligned intervals give a voxel's faces.
    """
    b, r = volume.shape[0], volume.shape[-1]
    samples = samples or 2 * r
    origins, directions = pixel_rays(cameras, height, width)
    safe = torch.where(directions.abs() < 1e-9, torch.full_like(directions, 1e-9), directions)
    t0, t1 = (-0.5 - origins) / safe, (0.5 - origins) / safe
    enter, leave = torch.minimum(t0, t1).amax(-1), torch.maximum(t0, t1).amin(-1)
    if not bool((cameras[:, 18] > 0.5).all()):
        enter = torch.where((cameras[:, 18:19] > 0.5), enter, enter.clamp(min=0.0))
    fractions = (torch.arange(samples, device=volume.device, dtype=torch.float32) + 0.5) / samples
    t = enter[..., None] + fractions * (leave - enter).clamp(min=0.0)[..., None]  # [B, N, S]
    points = origins[:, :, None] + t[..., None] * directions[:, :, None]  # [B, N, S, 3]
    # grid_sample reads a [x, y, z] grid as (D, H, W): its coordinates run (z, y, x).
    grid = (2.0 * points.flip(-1))[:, :, :, None]  # [B, N, S, 1, 3]
    occupied = F.grid_sample((volume != 0).float()[:, None], grid, mode="nearest", padding_mode="zeros",
                             align_corners=False)[:, 0, :, :, 0] > 0.5  # [B, N, S]
    occupied &= (leave > enter)[..., None]
    cams = cameras.float()
    near_z, far_z = depth_ranges(cams)
    R, tz = cams[:, 4:13].unflatten(-1, (3, 3)), cams[:, 15]
    z = torch.einsum("bi,bnsi->bns", R[:, 2], points) + tz[:, None, None]
    depth = (z - near_z[:, None, None]) / (far_z - near_z).clamp(min=1e-9)[:, None, None]
    half = (depth[..., 1:2] - depth[..., 0:1]).abs() / 2 if samples > 1 else torch.zeros_like(depth[..., :1])
    hit = occupied.any(-1)
    index = torch.arange(samples, device=volume.device)
    first = torch.where(occupied, index, samples).amin(-1).clamp(max=samples - 1)
    last = torch.where(occupied, index, -1).amax(-1).clamp(min=0)
    near = depth.gather(-1, first[..., None])[..., 0] - half[..., 0]
    far = depth.gather(-1, last[..., None])[..., 0] + half[..., 0]
    zero = torch.zeros_like(near)
    shape = (b, height, width)
    return hit.reshape(shape), torch.where(hit, near, zero).reshape(shape), torch.where(hit, far, zero).reshape(shape)


def rays_of_grid(volume: torch.Tensor, cameras: torch.Tensor, height: int,
                 width: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`march` for any camera, :func:`.geometry.ray_intervals` (exact) where the batch's
    cameras are one of the five views and the map has the grid's pixels."""
    view = table_view(cameras)
    if view is not None and height == width == volume.shape[-1]:
        return ray_intervals(volume, view)
    return march(volume, cameras, height, width)


def hull_rays(hits: torch.Tensor, cameras: torch.Tensor, resolution: int,
              views: Optional[Sequence[str]] = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each view's rays enter and leave the visual hull of silhouettes ``hits`` ``[B, V, h, w]``
    (bool), seen by cameras ``[B, V, D]``, carved at ``R^3``: ``(hit, near, far)`` ``[B, V, h, w]``.

    ``views``: the views' table names where every camera is its table view and ``h = w = R``;
    then the exact axis-aligned :func:`.geometry.hull_intervals`."""
    if views is not None:
        return hull_intervals(hits, views)
    hull = None
    for i in range(hits.shape[1]):
        seen = lift_through(hits[:, i, None].float(), cameras[:, i], resolution, mode="nearest")[:, 0] > 0.5
        hull = seen if hull is None else hull & seen
    rays = [march(hull, cameras[:, i], *hits.shape[-2:]) for i in range(hits.shape[1])]
    return tuple(torch.stack([ray[k] for ray in rays], dim=1) for k in range(3))


def interval_through(hit: torch.Tensor, near: torch.Tensor, far: torch.Tensor, cameras: torch.Tensor,
                     resolution: int, sharpness: float) -> torch.Tensor:
    """The soft grid ``[B, R, R, R]`` occupied along each ray between ``near`` and ``far``: maps
    ``[B, h, w]`` of a camera ``[B, D]``'s rays (``hit`` a probability), each voxel reading the
    maps where its centre projects; :func:`.geometry.interval_volume` for the five views at the
    grid's pixels."""
    view = table_view(cameras)
    if view is not None and near.shape[-1] == near.shape[-2] == resolution:
        return interval_volume(hit, near, far, view, sharpness)
    grid, depth = voxel_projections(cameras, resolution)
    maps = torch.stack([hit, near, far], dim=1)
    h, n, f = F.grid_sample(maps, grid.to(maps.dtype), mode="bilinear", padding_mode="border",
                            align_corners=False).flatten(2).unbind(1)
    s = sharpness * resolution
    return (h * torch.sigmoid(s * (depth - n)) * torch.sigmoid(s * (f - depth))).unflatten(-1, (resolution,) * 3)


def ray_grid_side(cameras: torch.Tensor, resolution: int, map_size: tuple[int, int]) -> tuple[int, int]:
    """The side of the maps a view's rays are read at: the grid's pixels for the five views (their
    rays are the grid's columns), else the encoder's map itself."""
    return (resolution, resolution) if table_view(cameras) is not None else tuple(map_size)


def resample_rays(maps: torch.Tensor, cameras: torch.Tensor, resolution: int, mode: str = "bilinear") -> torch.Tensor:
    """Maps ``[B, C, h, w]`` at the pixels their rays are read at (:func:`ray_grid_side`)."""
    return resample_maps(maps, resolution, mode) if table_view(cameras) is not None else maps


__all__ = [
    "hull_rays", "interval_through", "lift_through", "march", "pixel_rays", "ray_grid_side", "rays_of_grid",
    "resample_rays", "table_cameras", "table_view", "visual_hull_through", "voxel_projections",
]
