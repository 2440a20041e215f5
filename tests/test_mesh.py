"""Meshes of voxel grids: face counts, closed and outward-wound surfaces, and file round trips."""

import struct

import numpy as np
import pytest

from recon.core.contracts.errors import ReconError, ShapeError
from recon.core.outputs.mesh import (
    export_mesh,
    exposed_faces_mesh,
    marching_cubes_mesh,
    signed_volume,
)

# --- minimal readers, written from the format specifications ---------------------------------

def read_obj(path):
    vertices, faces = [], []
    for line in path.read_text().splitlines():
        kind, *values = line.split() or [""]
        if kind == "v":
            vertices.append([float(v) for v in values])
        elif kind == "f":
            faces.append([int(v.split("/")[0]) - 1 for v in values])
    return np.array(vertices, np.float32).reshape(-1, 3), np.array(faces, np.int64).reshape(-1, 3)


def read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    counts = {line.split()[1]: int(line.split()[2]) for line in header if line.startswith("element")}
    nv, nf = counts["vertex"], counts["face"]
    vertices = np.frombuffer(data, "<f4", nv * 3, end).reshape(nv, 3)
    records = np.frombuffer(data, [("n", "u1"), ("idx", "<i4", (3,))], nf, end + nv * 12)
    assert (records["n"] == 3).all() and len(data) == end + nv * 12 + nf * 13
    return vertices, records["idx"].astype(np.int64)


def read_stl(path):
    """Triangles of a binary STL, with corners welded by their coordinates (STL stores none shared)."""
    data = path.read_bytes()
    (n,) = struct.unpack("<I", data[80:84])
    assert len(data) == 84 + 50 * n
    records = np.frombuffer(data, [("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")], n, 84)
    vertices, faces = np.unique(records["v"].reshape(-1, 3), axis=0, return_inverse=True)
    return vertices, faces.reshape(-1, 3), records["normal"]


READERS = {".obj": read_obj, ".ply": read_ply, ".stl": lambda p: read_stl(p)[:2]}


# --- mesh properties -------------------------------------------------------------------------

def edge_use(faces):
    """How many triangles share each undirected edge, and whether every directed edge is unique."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    return counts, len(np.unique(directed, axis=0)) == len(directed)


def assert_closed_genus0_outward(vertices, faces, volume):
    counts, consistent = edge_use(faces)
    assert (counts == 2).all(), "every edge is shared by exactly two triangles"
    assert consistent, "neighbouring triangles traverse their shared edge in opposite directions"
    n_edges = len(counts)
    assert len(vertices) - n_edges + len(faces) == 2  # Euler characteristic of a sphere
    assert signed_volume(vertices, faces) == pytest.approx(volume, rel=1e-5)


def grid(res, *boxes):
    g = np.zeros((res,) * 3, bool)
    for lo, hi in boxes:
        g[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return g


def ball(res, radius):
    c = (np.indices((res,) * 3) + 0.5) / res - 0.5
    return (c**2).sum(axis=0) < radius**2


def test_single_voxel_is_a_cube_of_12_triangles_at_its_world_position():
    v, f = exposed_faces_mesh(grid(4, ((1, 2, 3), (2, 3, 4))))
    assert f.shape == (12, 3) and v.shape == (8, 3) and v.dtype == np.float32
    assert v.min(axis=0).tolist() == [1 / 4 - 0.5, 2 / 4 - 0.5, 3 / 4 - 0.5]
    assert v.max(axis=0).tolist() == [2 / 4 - 0.5, 3 / 4 - 0.5, 4 / 4 - 0.5]
    assert_closed_genus0_outward(v, f, volume=1 / 4**3)


def test_two_voxel_block_has_20_triangles():
    v, f = exposed_faces_mesh(grid(4, ((0, 0, 0), (2, 1, 1))))
    assert len(f) == 20 and len(v) == 12
    assert_closed_genus0_outward(v, f, volume=2 / 4**3)


def test_solid_shapes_are_closed_and_wound_outwards():
    for voxels in (
        ball(16, 0.4),
        grid(8, ((0, 0, 0), (8, 8, 8))),
        grid(8, ((1, 1, 1), (7, 3, 7)), ((1, 1, 1), (3, 7, 3))),
    ):
        v, f = exposed_faces_mesh(voxels)
        assert_closed_genus0_outward(v, f, volume=voxels.sum() / voxels.shape[0] ** 3)


def test_empty_grid_gives_an_empty_mesh():
    for mesh in (exposed_faces_mesh, marching_cubes_mesh):
        v, f = mesh(np.zeros((4, 4, 4), bool))
        assert v.shape == (0, 3) and f.shape == (0, 3)


def test_marching_cubes_is_closed_outward_and_close_to_the_voxel_volume():
    voxels = ball(24, 0.35)
    v, f = marching_cubes_mesh(voxels)
    counts, consistent = edge_use(f)
    assert (counts == 2).all() and consistent
    assert len(v) - len(counts) + len(f) == 2
    assert signed_volume(v, f) == pytest.approx(voxels.mean(), rel=0.05)
    assert np.abs(v).max() <= 0.5


def test_marching_cubes_closes_a_surface_that_touches_the_border():
    v, f = marching_cubes_mesh(np.ones((6, 6, 6), bool))
    counts, _ = edge_use(f)
    assert (counts == 2).all() and signed_volume(v, f) > 0
    assert v.min() == pytest.approx(-0.5) and v.max() == pytest.approx(0.5)


def test_marching_cubes_takes_probabilities_and_a_level():
    probs = ball(16, 0.45) * 0.5 + ball(16, 0.3) * 0.4  # 0.9 inside r=0.3, 0.5 out to 0.45
    inner, _ = marching_cubes_mesh(probs, level=0.7)
    outer, _ = marching_cubes_mesh(probs, level=0.3)
    assert np.linalg.norm(inner, axis=1).max() < np.linalg.norm(outer, axis=1).max()


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl"])
def test_export_reloads_with_the_same_closed_surface(tmp_path, suffix):
    voxels = grid(8, ((1, 1, 1), (3, 2, 2)), ((1, 1, 1), (2, 4, 2)))
    v, f = exposed_faces_mesh(voxels)
    path = tmp_path / f"mesh{suffix}"
    export_mesh(path, v, f)
    v2, f2 = READERS[suffix](path)
    assert len(f2) == len(f) == 2 * (4 * 6 - 2 * 3)  # an L of 4 voxels: 3 touching pairs hide 6 faces
    assert_closed_genus0_outward(v2, f2, volume=voxels.sum() / 8**3)
    assert np.array_equal(np.sort(v2[f2].reshape(-1, 3), axis=0), np.sort(v[f].reshape(-1, 3), axis=0))


def test_stl_normals_point_outwards(tmp_path):
    v, f = exposed_faces_mesh(grid(4, ((1, 1, 1), (2, 2, 2))))
    export_mesh(tmp_path / "cube.stl", v, f)
    vertices, faces, normals = read_stl(tmp_path / "cube.stl")
    outward = vertices[faces].mean(axis=1) - vertices.mean(axis=0)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)
    assert (np.einsum("ij,ij->i", normals, outward) > 0).all()


def test_export_refuses_unknown_extensions_and_bad_faces(tmp_path):
    v, f = exposed_faces_mesh(grid(2, ((0, 0, 0), (1, 1, 1))))
    with pytest.raises(ReconError, match=r"\.obj, \.ply, \.stl"):
        export_mesh(tmp_path / "mesh.fbx", v, f)
    with pytest.raises(ShapeError, match="face indices"):
        export_mesh(tmp_path / "mesh.obj", v, f + len(v))
