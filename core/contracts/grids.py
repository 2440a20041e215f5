"""The surface of a voxel grid, defined once for the metrics and the mesh export.

The surface of an occupancy grid is the set of its **exposed faces**: the faces of occupied
voxels whose neighbour across the face is empty or outside the grid. It is exactly the boundary
of the solid that the grid describes, so:

- the Chamfer distance and the F-Score are computed between the *centres of exposed faces*
  (one point per face, and all faces have the same area ``1/R^2``, so the points sample the
  surface uniformly by area, as the generator's point clouds do);
- the blocky mesh of :mod:`recon.core.outputs.mesh` draws these same faces.

Face centres lie on a half-voxel lattice, so two grids that share a face give the same point,
at distance exactly 0 (identical grids score an F-Score of 1 whatever the threshold).
"""

from __future__ import annotations

import numpy as np

from .errors import ShapeError


def cubic_grid(voxels, what: str = "voxels") -> np.ndarray:
    """The grid as a bool numpy array ``[R, R, R]``; a ShapeError names ``what`` otherwise."""
    grid = np.asarray(voxels)
    if grid.ndim != 3 or len(set(grid.shape)) != 1:
        raise ShapeError(f"{what} must be a cubic grid [R, R, R]; got shape {tuple(grid.shape)}")
    return grid.astype(bool, copy=False)


def exposed_faces(voxels) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exposed faces of a cubic bool grid ``[R, R, R]`` indexed ``[x, y, z]``.

    Returns ``(index, axis, sign)``: ``index`` int64 ``[F, 3]`` is the occupied voxel that owns
    the face, ``axis`` int64 ``[F]`` (0, 1, 2 for x, y, z) is the axis the face is normal to and
    ``sign`` int64 ``[F]`` (+1 or -1) its outward direction along that axis.
    """
    occ = cubic_grid(voxels)
    index, axis, sign = [], [], []
    for a in range(3):
        # With an empty layer at both ends of axis a, every exposed face normal to a is a
        # change of occupancy between neighbours lo = padded[q] and hi = padded[q + 1].
        pad = [(0, 0)] * 3
        pad[a] = (1, 1)
        padded = np.pad(occ, pad)
        before = (slice(None),) * a
        lo, hi = padded[before + (slice(None, -1),)], padded[before + (slice(1, None),)]
        idx = np.argwhere(lo != hi)
        # Occupied hi: the face is the -a face of voxel q (padded q + 1); else the +a face of q - 1.
        s = np.where(hi[tuple(idx.T)], -1, 1)
        idx[:, a] -= s > 0
        index.append(idx)
        axis.append(np.full(len(idx), a))
        sign.append(s)
    return np.concatenate(index), np.concatenate(axis), np.concatenate(sign)


def face_centres_voxel_units(voxels) -> np.ndarray:
    """Centres of the exposed faces, float64 ``[F, 3]``, in voxel units from the grid's corner.

    Voxel ``(i, j, k)`` spans ``[i, i+1] x [j, j+1] x [k, k+1]`` in these units; the values are
    multiples of 0.5, exact in floating point, so faces that coincide compare exactly equal.
    """
    index, axis, sign = exposed_faces(voxels)
    centres = index + 0.5
    centres[np.arange(len(index)), axis] += 0.5 * sign
    return centres


def surface_points(voxels) -> np.ndarray:
    """Centres of the exposed faces, float64 ``[F, 3]``, in the world coordinates of CONVENTIONS.

    Voxel ``(i, j, k)`` has its centre at ``((i, j, k) + 0.5) / R - 0.5``; the centre of its
    ``+x`` face is that centre plus ``(0.5 / R, 0, 0)``, and so on.
    """
    grid = cubic_grid(voxels)
    return face_centres_voxel_units(grid) / grid.shape[0] - 0.5
