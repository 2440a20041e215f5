"""Rays against triangles, exactly, in numpy: the first hit of each pixel's ray through a camera (what
the mesh renderer draws), and every crossing of the grid's columns of voxel centres (what the mesh
voxelizer counts).

A ray meets a triangle only where its pixel's centre lies inside the triangle's projection, so each
triangle is tested against the pixels of its projected bounding box alone: the work grows with the
image area the triangles cover, not with pixels times triangles, and no test is left out.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from ..contracts.cameras import Camera

PAIRS_AT_ONCE = 1 << 20  # (triangle, pixel) pairs tested in one go: about 200 MB of float64 temporaries
# Barycentric slack of a hit: a pixel centre on the edge two triangles share hits one of them, whatever
# the rounding; a pixel hit twice keeps the nearer.
EDGE_SLACK = 1e-9
NEAR_PLANE = 1e-6  # a pinhole camera sees what is in front of it by more than this


def _pairs(lo: np.ndarray, hi: np.ndarray, width: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """For boxes of cells ``lo..hi`` (inclusive integer ``[F, 2]``, (row, col)) of a ``width``-column
    grid, the pairs (box, row-major cell) they cover, a few million at a time."""
    counts = np.clip(hi - lo + 1, 0, None)
    cols = counts[:, 1]
    sizes = counts[:, 0] * cols
    ends = np.cumsum(sizes)
    start = 0
    while start < len(sizes):
        stop = max(int(np.searchsorted(ends, ends[start] - sizes[start] + PAIRS_AT_ONCE, side="right")), start + 1)
        box = np.repeat(np.arange(start, stop), sizes[start:stop])
        firsts = ends[start:stop] - sizes[start:stop] - (ends[start] - sizes[start])  # of each box, in this chunk
        within = np.arange(len(box)) - np.repeat(firsts, sizes[start:stop])
        row = lo[box, 0] + within // cols[box]
        col = lo[box, 1] + within % cols[box]
        yield box, row * width + col
        start = stop


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross's generality costs it twice this.
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], -1)


def _moller_trumbore(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distance along each ray ``[N, 3]`` to its triangle ``[N, 3, 3]`` (inf: no hit)."""
    a = triangles[:, 0]
    e1, e2 = triangles[:, 1] - a, triangles[:, 2] - a
    p = _cross(directions, e2)
    det = (e1 * p).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = origins - a
        u = (s * p).sum(-1) * inv
        q = _cross(s, e1)
        v = (directions * q).sum(-1) * inv
        t = (e2 * q).sum(-1) * inv
    inside = (det != 0) & (u >= -EDGE_SLACK) & (v >= -EDGE_SLACK) & (u + v <= 1 + EDGE_SLACK)
    return np.where(inside, t, np.inf)


def _near_projection(uv: np.ndarray, pixel: np.ndarray, width: int) -> np.ndarray:
    """Whether each pixel centre ``[N]`` (row major) lies in its triangle's projection ``uv`` ``[N, 3, 2]``,
    or within a thousandth of a pixel of it: a cheap test that drops most of a box's pixels before the
    exact one (a triangle in front of a camera projects to the triangle of its projected corners)."""
    p = np.stack([pixel % width, pixel // width], -1).astype(np.float64)
    area = np.zeros(len(p))
    edges = []
    for i in range(3):
        a, b = uv[:, i], uv[:, (i + 1) % 3]
        d = b - a
        edges.append((d[:, 0] * (p[:, 1] - a[:, 1]) - d[:, 1] * (p[:, 0] - a[:, 0]), np.hypot(d[:, 0], d[:, 1])))
        area += a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    side = np.where(area >= 0, 1.0, -1.0)
    return np.logical_and.reduce([e * side >= -1e-3 * length for e, length in edges])


def first_hits(camera: Camera, triangles: np.ndarray,
               closed: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pixel's first hit through ``camera`` on ``triangles`` (world ``[F, 3, 3]``): the triangle
    its ray hits first (``[H * W]``, row major; -1: none), and for the pixels that hit, the world
    point ``[n, 3]`` and the ray's direction ``[n, 3]``. ``closed``: the triangles bound a solid and
    face outwards, so a ray meets a face turned away from the camera only after one turned to it."""
    size = camera.width * camera.height
    origins, directions = camera.rays()
    best = np.full(size, np.inf)
    face = np.full(size, -1)
    if closed:
        normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
        towards = camera.forward if camera.orthographic else triangles[:, 0] - camera.centre
        face_of = np.flatnonzero((normals * towards).sum(-1) <= 0)
        triangles = triangles[face_of]
    else:
        face_of = np.arange(len(triangles))
    uv, depth = camera.project(triangles.reshape(-1, 3))
    uv, depth = uv.reshape(-1, 3, 2), depth.reshape(-1, 3)
    lo = np.ceil(uv.min(1)[:, ::-1] - EDGE_SLACK).astype(np.int64)
    hi = np.floor(uv.max(1)[:, ::-1] + EDGE_SLACK).astype(np.int64)
    if not camera.orthographic:
        # A triangle reaching behind the camera does not project to its box: every pixel is tested.
        behind = (depth <= NEAR_PLANE).any(1)
        lo[behind], hi[behind] = 0, (camera.height - 1, camera.width - 1)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, (camera.height - 1, camera.width - 1))
    ahead = np.ones(len(triangles), bool) if camera.orthographic else ~behind
    for tri, pixel in _pairs(lo, hi, camera.width):
        near = _near_projection(uv[tri], pixel, camera.width) | ~ahead[tri]
        tri, pixel = tri[near], pixel[near]
        t = _moller_trumbore(origins[pixel], directions[pixel], triangles[tri])
        ok = np.isfinite(t) & ((t > 0) | camera.orthographic)
        tri, pixel, t = tri[ok], pixel[ok], t[ok]
        order = np.lexsort((t, pixel))  # per pixel nearest first; stable, so ties keep the lower triangle
        pixel, first = np.unique(pixel[order], return_index=True)
        nearer = t[order][first] < best[pixel]
        best[pixel[nearer]] = t[order][first][nearer]
        face[pixel[nearer]] = tri[order][first][nearer]
    hit = face >= 0
    face[hit] = face_of[face[hit]]
    return face, origins[hit] + best[hit, None] * directions[hit], directions[hit]


def _edge(lo: np.ndarray, hi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Twice the signed area of (lo, hi, p) in the plane, the sign of p's side of the edge, with ties
    broken as if p were moved by an infinitesimal step along +x, then +y (simulation of simplicity):
    never 0 for an edge of non-zero length."""
    d = hi - lo
    value = d[..., 0] * (p[..., 1] - lo[..., 1]) - d[..., 1] * (p[..., 0] - lo[..., 0])
    tie = np.where(d[..., 1] != 0, -d[..., 1], d[..., 0])
    return np.sign(np.where(value != 0, value, tie))


def _side(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> np.ndarray:
    """:func:`_edge` of the directed edge a -> b, computed on the edge with its ends in a fixed order,
    so that the two triangles sharing an edge get exactly opposite answers."""
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    lo, hi = np.where(swap[..., None], b, a), np.where(swap[..., None], a, b)
    return np.where(swap, -1.0, 1.0) * _edge(lo, hi, p)


def column_crossings(triangles: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the vertical lines through the voxel centres' columns cross ``triangles`` (world ``[F, 3, 3]``
    in the unit cube): the column (``i * R + j`` of ``grid[i, j, :]``), the height of the crossing, and +1
    where the triangle's normal points up (the line leaves the solid there), -1 where it points down.

    Exact for every column: a line through an edge or a vertex crosses exactly one of the triangles
    around it when they lie on both sides, none or two when they fold over it, as a line moved off it by
    an infinitesimal step would; so the crossings of a closed surface always pair up."""
    xy = triangles[..., :2]
    grid = lambda v: (v + 0.5) * resolution - 0.5  # noqa: E731 (world to fractional column index)
    lo = np.maximum(np.ceil(grid(xy.min(1)) - EDGE_SLACK), 0).astype(np.int64)
    hi = np.minimum(np.floor(grid(xy.max(1)) + EDGE_SLACK), resolution - 1).astype(np.int64)
    columns, heights, signs = [], [], []
    for tri, column in _pairs(lo, hi, resolution):
        p = np.stack([column // resolution, column % resolution], -1)
        p = (p + 0.5) / resolution - 0.5
        a, b, c = (xy[tri, k] for k in range(3))
        orientation = _side(a, b, c)
        w = np.stack([_side(b, c, p), _side(c, a, p), _side(a, b, p)], -1)
        inside = (w == orientation[:, None]).all(-1)
        tri, column, p, orientation = tri[inside], column[inside], p[inside], orientation[inside]
        columns.append(column)
        heights.append(_height(triangles[tri], p))
        signs.append(orientation)
    if not columns:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    return np.concatenate(columns), np.concatenate(heights), np.concatenate(signs)


def _height(triangles: np.ndarray, p: np.ndarray) -> np.ndarray:
    """z of the triangles' planes at the points ``p`` ``[N, 2]`` inside their projections."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]

    def area(u, v, w):
        return (v[:, 0] - u[:, 0]) * (w[:, 1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (w[:, 0] - u[:, 0])

    total = area(a, b, c)
    la, lb = area(p, b, c) / total, area(a, p, c) / total
    return la * a[:, 2] + lb * b[:, 2] + (1.0 - la - lb) * c[:, 2]
