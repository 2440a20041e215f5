"""Solid occupancy grids ``[R, R, R]`` (bool, ``[x, y, z]``) of a posed shape.

``exact``: a voxel is occupied when its centre is inside the shape (the default; it agrees with
the rendered silhouettes by construction). ``paper``: the route of EnhancedPix2Vox's data
generation: voxelise dense surface points, fill the inside, smooth with a Gaussian filter,
threshold and close small gaps.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..contracts.geometry import voxel_centres
from .points import sample_surface
from .pose import Pose
from .solids import Shape

VOXELIZERS: tuple[str, ...] = ("exact", "paper")


def voxelize_exact(shape: Shape, pose: Pose, resolution: int) -> np.ndarray:
    centres = voxel_centres(resolution)
    return shape.sdf(pose.to_local(centres)) <= 0.0


def voxelize_paper(shape: Shape, pose: Pose, resolution: int, mesh, rng: np.random.Generator,
                   sigma: float = 0.5) -> np.ndarray:
    # Enough points that every surface voxel receives several of them.
    count = 40 * resolution * resolution
    surface = pose.to_world(sample_surface(shape, mesh, count, rng))
    solid = ndimage.binary_fill_holes(shell(surface, resolution))
    smooth = ndimage.gaussian_filter(solid.astype(np.float32), sigma=sigma) >= 0.5
    return ndimage.binary_closing(smooth, iterations=1, border_value=0)


def shell(points: np.ndarray, resolution: int) -> np.ndarray:
    """The voxels holding world ``points`` ``[N, 3]``."""
    index = np.clip(np.floor((points + 0.5) * resolution).astype(int), 0, resolution - 1)
    grid = np.zeros((resolution,) * 3, dtype=bool)
    grid[index[:, 0], index[:, 1], index[:, 2]] = True
    return grid


def voxelize(method: str, shape: Shape, pose: Pose, resolution: int, mesh,
             rng: np.random.Generator) -> np.ndarray:
    if method == "exact":
        return voxelize_exact(shape, pose, resolution)
    if method == "paper":
        return voxelize_paper(shape, pose, resolution, mesh, rng)
    raise ValueError(f"unknown voxelizer {method!r}; known: {', '.join(VOXELIZERS)}")
