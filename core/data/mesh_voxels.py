"""Solid occupancy grids ``[R, R, R]`` (bool, ``[x, y, z]``) of a mesh placed in the unit cube.

- ``winding``, for a closed mesh (every edge shared by two faces, the faces oriented alike): a
  voxel is occupied when the mesh's winding number about its centre is positive. That is "the
  centre is inside the solid", exactly, and parts that overlap count once.
- ``shell``, the fallback for an open or broken mesh, whose inside is not defined: the voxels
  within half a voxel of its surface, with the cavities they close filled.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from trimesh.remesh import subdivide_to_size

from .raycast import column_crossings
from .voxelize import shell

MESH_RULES: tuple[str, ...] = ("winding", "shell")


def voxelize_mesh(vertices: np.ndarray, faces: np.ndarray, resolution: int, closed: bool) -> tuple[np.ndarray, str]:
    """The grid of a mesh (world ``vertices`` ``[N, 3]`` in the unit cube, ``faces`` ``[F, 3]``) and the
    rule that made it: ``winding`` for a ``closed`` mesh, ``shell`` else."""
    if closed:
        return mesh_winding(vertices[faces], resolution), "winding"
    return mesh_shell(vertices, faces, resolution), "shell"


def mesh_winding(triangles: np.ndarray, resolution: int) -> np.ndarray:
    """Occupied where the winding number of the outward-facing triangles ``[F, 3, 3]`` about the voxel
    centre is positive: counted along the vertical line through each column of centres, +1 for
    every face it enters from below before reaching the centre, -1 for every face it leaves."""
    columns, heights, signs = column_crossings(triangles, resolution)
    # The first centre above each crossing: (k + 0.5) / R - 0.5 > height.
    first = np.clip(np.floor((heights + 0.5) * resolution - 0.5).astype(np.int64) + 1, 0, resolution)
    steps = np.zeros((resolution * resolution, resolution + 1))
    np.add.at(steps, (columns, first), -signs)
    winding = np.cumsum(steps[:, :resolution], axis=1)
    return (winding > 0.5).reshape((resolution,) * 3)


def mesh_shell(vertices: np.ndarray, faces: np.ndarray, resolution: int) -> np.ndarray:
    """The voxels whose centre lies within half a voxel of the surface, and the cavities they close
    (6-connected) filled: no 6-connected path of centres crosses such a band, so a surface with
    holes smaller than a voxel is filled as a closed one.

    Distances are to the vertices of the surface split until no edge is longer than a quarter voxel,
    which are within a quarter voxel / sqrt(3) of every point of it: the band is widened by that much,
    so that it holds every centre within half a voxel of the surface."""
    spacing = 0.25 / resolution
    dense, _ = subdivide_to_size(vertices, faces, max_edge=spacing, max_iter=32)
    # A centre that near a vertex is in the voxel holding the vertex or one around it.
    near = np.argwhere(ndimage.binary_dilation(shell(dense, resolution), np.ones((3, 3, 3), bool)))
    limit = 0.5 / resolution + spacing / np.sqrt(3)
    distance, _ = cKDTree(dense).query((near + 0.5) / resolution - 0.5, distance_upper_bound=limit * (1 + 1e-9))
    band = np.zeros((resolution,) * 3, dtype=bool)
    band[tuple(near[distance <= limit].T)] = True
    return ndimage.binary_fill_holes(band)
