"""Triangle meshes of voxel grids, and their export as OBJ, PLY and STL.

Two meshes of a grid, both in the world coordinates of docs/conventions.md (voxel ``(i, j, k)``
spans ``[i/R - 0.5, (i+1)/R - 0.5]`` along x, and so on) and both wound counter-clockwise seen
from outside (normals point out, so the signed volume is positive):

- :func:`exposed_faces_mesh`: the blocky surface, two triangles per exposed voxel face
  (the faces of :mod:`recon.core.contracts.grids`), with vertices welded on the grid's
  corner lattice. It is closed and manifold wherever no two voxels touch only along an
  edge or at a corner (there an edge is shared by four triangles).
- :func:`marching_cubes_mesh`: a smooth surface from ``skimage.measure.marching_cubes``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Union

import numpy as np

from ..contracts.errors import ReconError, ShapeError
from ..contracts.grids import cubic_grid, exposed_faces

PathLike = Union[str, Path]

# The corners of a unit square in the plane of the two axes that follow `a` cyclically
# (b = a+1, c = a+2), counter-clockwise seen from +a: e_b x e_c = e_a, so this order gives
# normal +a; reversed, -a.
_SQUARE_CCW = np.array([(0, 0), (1, 0), (1, 1), (0, 1)])


def _face_corners() -> np.ndarray:
    """Corner offsets ``[3 axes, 2 signs (-, +), 4 corners, 3]`` of a voxel's faces, outward CCW."""
    table = np.zeros((3, 2, 4, 3), dtype=np.int64)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for s, order in ((0, _SQUARE_CCW[::-1]), (1, _SQUARE_CCW)):
            table[a, s, :, a] = s  # the -a face lies on the voxel's low plane, +a on its high one
            table[a, s, :, b] = order[:, 0]
            table[a, s, :, c] = order[:, 1]
    return table


_FACE_CORNERS = _face_corners()


def _empty_mesh() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3), dtype=np.float32), np.zeros((0, 3), dtype=np.int64)


def exposed_faces_mesh(voxels) -> tuple[np.ndarray, np.ndarray]:
    """The blocky mesh of a bool grid: ``(vertices float32 [N, 3], faces int64 [M, 3])``."""
    grid = cubic_grid(voxels)
    res = grid.shape[0]
    index, axis, sign = exposed_faces(grid)
    if len(index) == 0:
        return _empty_mesh()
    corners = index[:, None, :] + _FACE_CORNERS[axis, (sign > 0).astype(np.int64)]  # [F, 4, 3]
    # Corners are points of the (R+1)^3 lattice; numbering them welds shared vertices.
    lattice_ids = np.ravel_multi_index(corners.reshape(-1, 3).T, (res + 1,) * 3)
    unique_ids, quad_vertices = np.unique(lattice_ids, return_inverse=True)
    quads = quad_vertices.reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    lattice = np.stack(np.unravel_index(unique_ids, (res + 1,) * 3), axis=1)
    return (lattice / res - 0.5).astype(np.float32), faces.astype(np.int64)


def marching_cubes_mesh(voxels_or_probs, level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The smooth mesh of the ``level`` isosurface of a grid of occupancies or probabilities.

    The grid is padded with an empty layer so the surface closes where the object touches the
    grid's border. Vertices are in world coordinates (voxel centres at ``(idx + 0.5)/R - 0.5``);
    a grid with no value above ``level`` gives an empty mesh.
    """
    from skimage.measure import marching_cubes  # imported here: skimage is slow to import

    grid = np.asarray(voxels_or_probs, dtype=np.float32)
    if grid.ndim != 3 or len(set(grid.shape)) != 1:
        raise ShapeError(f"marching cubes needs a cubic grid [R, R, R]; got shape {grid.shape}")
    padded = np.pad(grid, 1)
    if not padded.min() < level < padded.max():
        return _empty_mesh()
    verts, faces, _, _ = marching_cubes(padded, level)
    # Padded index p is voxel p - 1, whose centre is at (p - 1 + 0.5) / R - 0.5.
    vertices = ((verts - 0.5) / grid.shape[0] - 0.5).astype(np.float32)
    faces = faces.astype(np.int64)
    # skimage's winding depends on its gradient convention; make the normals point outwards.
    if signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1].copy()
    return vertices, faces


def signed_volume(vertices, faces) -> float:
    """Volume enclosed by a closed triangle mesh; positive when its normals point outwards."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _checked(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ShapeError(f"a mesh needs vertices [N, 3] and faces [M, 3]; got {v.shape} and {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ShapeError(f"face indices must lie in [0, {len(v)}); got {f.min()}..{f.max()}")
    return v, f.astype(np.int64)


def write_obj(path: PathLike, vertices, faces) -> None:
    """Wavefront OBJ, text: ``v x y z`` lines, then ``f a b c`` lines (1-based indices)."""
    v, f = _checked(vertices, faces)
    with open(path, "w", encoding="ascii") as out:
        out.write("# recon mesh\n")
        np.savetxt(out, v, fmt="v %.9g %.9g %.9g")  # 9 digits: a float32 reads back exactly
        np.savetxt(out, f + 1, fmt="f %d %d %d")


def write_ply(path: PathLike, vertices, faces) -> None:
    """Binary little-endian PLY: float32 x, y, z per vertex; uchar count + int32 indices per face."""
    v, f = _checked(vertices, faces)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment recon mesh\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    face_records = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_records["n"] = 3
    face_records["idx"] = f
    with open(path, "wb") as out:
        out.write(header.encode("ascii"))
        out.write(v.astype("<f4").tobytes())
        out.write(face_records.tobytes())


STL_TRIANGLE = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def write_stl(path: PathLike, vertices, faces) -> None:
    """Binary STL: 80-byte header, uint32 count, then per triangle its unit normal and corners."""
    v, f = _checked(vertices, faces)
    tri = v[f].astype(np.float64)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    records = np.zeros(len(f), dtype=STL_TRIANGLE)
    records["normal"] = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    records["v"] = tri
    with open(path, "wb") as out:
        out.write(b"recon mesh".ljust(80, b" "))
        out.write(np.uint32(len(f)).astype("<u4").tobytes())
        out.write(records.tobytes())


MESH_WRITERS: dict[str, Callable[[PathLike, np.ndarray, np.ndarray], None]] = {
    ".obj": write_obj,
    ".ply": write_ply,
    ".stl": write_stl,
}


def export_mesh(path: PathLike, vertices, faces) -> None:
    """Write a mesh in the format that the file's extension names (.obj, .ply or .stl)."""
    suffix = Path(path).suffix.lower()
    if suffix not in MESH_WRITERS:
        raise ReconError(
            f"cannot write a mesh to {path}: unknown extension {suffix or '(none)'!r}; "
            f"use one of {', '.join(MESH_WRITERS)}"
        )
    MESH_WRITERS[suffix](path, vertices, faces)
