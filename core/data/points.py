"""Surface points sampled uniformly by area, for any SDF shape.

Marching cubes on a fine grid of the SDF gives triangles whose areas approximate the surface's;
a point drawn on a triangle chosen with probability proportional to its area, then projected
onto the exact surface by Newton steps, is uniform by area up to the small error of the mesh.
"""

from __future__ import annotations

import numpy as np
from skimage.measure import marching_cubes

from .solids import Shape

MESH_CELLS = 64  # along the shape's largest side


def surface_mesh(shape: Shape, cells: int = MESH_CELLS) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``[N, 3]`` (local frame) and faces ``[M, 3]`` of the shape's zero level set."""
    lo = -shape.half_extents - 2.0 / cells
    step = (2 * shape.half_extents.max() + 4.0 / cells) / cells
    counts = np.ceil((2 * shape.half_extents + 4.0 / cells) / step).astype(int) + 1
    axes = [lo[a] + step * np.arange(counts[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    verts, faces, _, _ = marching_cubes(shape.sdf(grid), level=0.0, spacing=(step,) * 3)
    return verts + lo, faces


def sample_surface(shape: Shape, mesh: tuple[np.ndarray, np.ndarray], count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """``count`` local points on the surface, uniform by area."""
    verts, faces = mesh
    a, b, c = (verts[faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1)
    chosen = rng.choice(len(faces), size=count, p=area / area.sum())
    # Uniform barycentric coordinates: reflect the unit square's upper triangle onto the lower.
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    p = a[chosen] + u[:, None] * (b[chosen] - a[chosen]) + v[:, None] * (c[chosen] - a[chosen])
    return shape.project(p)
