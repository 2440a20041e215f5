"""Procedural shape families beyond the eight kinds: constructive solids, superquadrics, solids of
revolution, extrusions, thin plates and rods, and objects of several parts (docs/shapes.md).

Each family is a registered kind (:data:`FAMILIES`) with a declared parameter range: every entry of a
shape's ``params`` (a number, or each number of a list) lies in ``family.ranges[name]``, which a test
checks over many draws. The shapes follow the eight kinds' conventions (shapes.py): centred on their
bounding box (``half_extents`` is the true one), largest dimension 1, upright along +z. Their SDFs are
trees of parts: the existing primitives (Cylinder, Cone, Ellipsoid, a one-plane Polytope) and a few
more below, moved rigidly or scaled uniformly, united (min), cut (max(a, -b)), intersected (max) or
offset. Every node keeps a Lipschitz constant <= 1 and the right zero set, so the whole is a lower
bound of the true distance: what the sphere tracer and the voxelizer need, unchanged.

``thinnest`` is the thinnest wall, plate, rod or part a family builds (local units). A part at
least ``MIN_THICKNESS`` thick stays at least about 1.5 voxels thick at 32^3 in any pose: the pose
scales the largest rotated extent (at most ``2 |half_extents|``) to 0.7..0.94 of the cube.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from scipy.interpolate import PchipInterpolator

from .solids import Cone, Cylinder, Ellipsoid, Polytope, Shape, fit_largest

MIN_THICKNESS = 0.12  # local units: walls, plates, rod diameters
POLYGON_CHUNK = 32768  # points per step of a polygon's distance: [chunk, edges] arrays


# ---------------------------------------------------------------------------------------------- parts
# A part is anything with ``sdf(p [..., 3]) -> [...]`` of Lipschitz constant <= 1 (a Shape is one).

@dataclass(frozen=True)
class Box:
    """An axis-aligned box of half sides ``half``, centred on the origin: the exact distance (the cube
    kind's half-space polytope is exact only inside, which makes a tracer crawl past its edges)."""

    half: np.ndarray

    def sdf(self, p):
        q = np.abs(p) - self.half
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


@dataclass(frozen=True)
class Capsule:
    """The points within ``radius`` of the segment ``a``-``b``: exact."""

    a: np.ndarray
    b: np.ndarray
    radius: float

    def sdf(self, p):
        ab = self.b - self.a
        ap = p - self.a
        t = np.clip((ap @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return np.linalg.norm(ap - t[..., None] * ab, axis=-1) - self.radius


def _norm_lipschitz(q: float) -> float:
    """The Lipschitz constant of the 2D q-norm against the Euclidean one."""
    return 2.0 ** max(0.0, 1.0 / q - 0.5)


@dataclass(frozen=True)
class Superquadric:
    """Barr's superellipsoid of semi-axes ``axes`` and exponents ``e1`` (along z) and ``e2`` (in the x-y
    plane): ``|| (|| (x/a, y/b) ||_(2/e2), z/c) ||_(2/e1) = 1``. The nested norm minus 1, times the
    smallest semi-axis over the norms' Lipschitz constants, is a lower bound of the distance."""

    axes: np.ndarray
    e1: float
    e2: float

    def sdf(self, p):
        q1, q2 = 2.0 / self.e1, 2.0 / self.e2
        u = np.abs(p / self.axes)
        inner = (u[..., 0] ** q2 + u[..., 1] ** q2) ** (1.0 / q2)
        outer = (inner ** q1 + u[..., 2] ** q1) ** (1.0 / q1)
        lipschitz = _norm_lipschitz(q1) * max(_norm_lipschitz(q2), 1.0) / float(self.axes.min())
        return (outer - 1.0) / lipschitz


@dataclass(frozen=True)
class Polygon:
    """A simple 2D polygon (vertices ``[n, 2]`` in order): the exact signed distance of points ``[..., 2]``
    (Quilez's winding-parity form)."""

    vertices: np.ndarray

    def sdf(self, q):
        v = self.vertices
        e = np.roll(v, 1, axis=0) - v  # edge i runs from vertex i to vertex i - 1
        ee = (e * e).sum(-1)
        flat = q.reshape(-1, 2)
        out = np.empty(len(flat))
        for start in range(0, len(flat), POLYGON_CHUNK):  # all edges at once, a chunk of points at a time
            p = flat[start:start + POLYGON_CHUNK]
            w = p[:, None, :] - v  # [n, edges, 2]
            t = np.clip((w * e).sum(-1) / ee, 0.0, 1.0)
            b = w - e * t[..., None]
            c1 = p[:, None, 1] >= v[:, 1]
            c2 = p[:, None, 1] < np.roll(v, 1, axis=0)[:, 1]
            c3 = e[:, 0] * w[..., 1] > e[:, 1] * w[..., 0]
            inside = ((c1 & c2 & c3) | (~c1 & ~c2 & ~c3)).sum(-1) % 2 == 1  # the crossings' parity
            out[start:start + POLYGON_CHUNK] = np.where(inside, -1.0, 1.0) * np.sqrt((b * b).sum(-1).min(-1))
        return out.reshape(q.shape[:-1])


@dataclass(frozen=True)
class Revolved:
    """The solid swept by a ``profile`` polygon of the (radius >= 0, z) half plane about the z axis."""

    profile: Polygon

    def sdf(self, p):
        radial = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
        return self.profile.sdf(np.stack([radial, p[..., 2]], axis=-1))


@dataclass(frozen=True)
class Extruded:
    """A ``profile`` polygon of the x-y plane extruded along z over ``[-half_height, half_height]``: exact."""

    profile: Polygon
    half_height: float

    def sdf(self, p):
        dx = self.profile.sdf(p[..., :2])
        dz = np.abs(p[..., 2]) - self.half_height
        return np.minimum(np.maximum(dx, dz), 0.0) + np.sqrt(np.maximum(dx, 0.0) ** 2 + np.maximum(dz, 0.0) ** 2)


@dataclass(frozen=True)
class Moved:
    """``part`` scaled by ``scale``, turned by ``rotation`` (its columns: the part's axes in the parent
    frame) and moved to ``offset``: a parent point ``p = scale * rotation q + offset``."""

    part: object
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    scale: float = 1.0

    def sdf(self, p):
        return self.scale * self.part.sdf((p - self.offset) @ self.rotation / self.scale)


@dataclass(frozen=True)
class Union:
    parts: tuple

    def sdf(self, p):
        return np.minimum.reduce([part.sdf(p) for part in self.parts])


@dataclass(frozen=True)
class Intersection:
    parts: tuple

    def sdf(self, p):
        return np.maximum.reduce([part.sdf(p) for part in self.parts])


@dataclass(frozen=True)
class Cut:
    """``base`` with each of ``cuts`` taken away: max(a, -b), still a lower bound."""

    base: object
    cuts: tuple

    def sdf(self, p):
        return np.maximum(self.base.sdf(p), -np.minimum.reduce([c.sdf(p) for c in self.cuts]))


@dataclass(frozen=True)
class Offset:
    """``part``'s field plus ``by``: the region at least ``by`` inside it (``by`` > 0)."""

    part: object
    by: float

    def sdf(self, p):
        return self.part.sdf(p) + self.by


def _cylinder(radius: float, half_height: float) -> Cylinder:
    return Cylinder("part", {}, np.array([radius, radius, half_height]))


def _sphere(radius: float) -> Ellipsoid:
    return Ellipsoid("part", {}, np.full(3, radius))  # equal semi-axes: the bound is the exact distance


def _above(z: float) -> Polytope:
    """The half space z >= ``z``."""
    return Polytope("part", {}, np.full(3, np.inf), normals=np.array([[0.0, 0.0, -1.0]]), offsets=np.array([-z]))


# The part's z axis turned onto x, y or z (cyclic permutations: proper rotations).
AXIS_TURNS = (np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]), np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]]), np.eye(3))


# ---------------------------------------------------------------------------------------------- shapes

@dataclass
class Procedural(Shape):
    """A shape of a procedural family: its SDF is ``body``'s; ``thinnest``: its thinnest wall, plate,
    rod or part (local units)."""

    body: object = None
    thinnest: float = 0.0

    def sdf(self, p):
        return self.body.sdf(p)


@dataclass(frozen=True)
class Family:
    name: str
    summary: str
    ranges: Mapping[str, tuple[float, float]]  # each param (a number, or each number of a list) lies in [low, high]
    make: Callable[["Draws"], Procedural]


class Draws:
    """Draws from a family's declared ranges: uniform for numbers, uniform integers for counts."""

    def __init__(self, rng: np.random.Generator, ranges: Mapping[str, tuple[float, float]]):
        self.rng, self.ranges = rng, ranges

    def __call__(self, name: str, size: int | None = None):
        low, high = self.ranges[name]
        return self.rng.uniform(low, high, size)

    def whole(self, name: str, size: int | None = None):
        low, high = self.ranges[name]
        return self.rng.integers(int(low), int(high) + 1, size)


FAMILIES: dict[str, Family] = {}


def family(name: str, summary: str, **ranges: tuple[float, float]):
    def register(make: Callable[[Draws], Procedural]) -> Callable[[Draws], Procedural]:
        if name in FAMILIES:
            raise ValueError(f"shape family {name!r} is registered twice")
        FAMILIES[name] = Family(name, summary, ranges, make)
        return make
    return register


def random_procedural(kind: str, rng: np.random.Generator) -> Procedural:
    spec = FAMILIES[kind]
    return spec.make(Draws(rng, spec.ranges))


def _floats(values) -> list[float]:
    return [float(v) for v in np.ravel(values)]


@family("drilled_box", "a box drilled through by one to three round holes, each along another axis",
        depth=(0.5, 1.0), height=(0.5, 1.0), holes=(1, 3), hole_axes=(0, 2), hole_radii=(0.03, 0.3),
        hole_centres=(-0.5, 0.5))
def _drilled_box(draw: Draws) -> Procedural:
    half = np.array([0.5, draw("depth") / 2, draw("height") / 2])
    axes = draw.rng.permutation(3)[: draw.whole("holes")]
    holes, radii, centres = [], [], []
    for axis in axes:
        across = [a for a in range(3) if a != axis]
        room = half[across].min() - MIN_THICKNESS  # >= 0.13: the wall left beside the hole
        radius = draw.rng.uniform(0.35, 0.7) * room
        slack = half[across] - MIN_THICKNESS - radius
        centre = np.zeros(3)
        centre[across] = draw.rng.uniform(-1.0, 1.0, 2) * slack
        holes.append(Moved(_cylinder(radius, 1.0), centre, AXIS_TURNS[axis]))
        radii.append(radius)
        centres += list(centre[across])
    params = {"depth": 2 * half[1], "height": 2 * half[2], "holes": len(axes), "hole_axes": _floats(axes),
              "hole_radii": radii, "hole_centres": centres}
    return Procedural("drilled_box", params, half, body=Cut(Box(half), tuple(holes)), thinnest=MIN_THICKNESS)


@family("cup", "an open vessel: a round or square solid hollowed from the top, leaving walls and a base",
        square=(0, 1), ratio=(0.5, 1.6), width=(0.6, 1.0), height=(0.5, 1.0), wall=(0.12, 0.18), base=(0.12, 0.2))
def _cup(draw: Draws) -> Procedural:
    square = int(draw.whole("square"))
    ratio = draw("ratio")
    width, height = fit_largest(1.0, ratio)
    wall, base = draw("wall"), draw("base")
    r, hz = width / 2, height / 2
    solid = Box(np.array([r, r, hz])) if square else _cylinder(r, hz)
    inner = Box(np.array([r - wall, r - wall, hz])) if square else _cylinder(r - wall, hz)
    body = Cut(solid, (Moved(inner, np.array([0.0, 0.0, base])),))
    params = {"square": square, "ratio": ratio, "width": width, "height": height, "wall": wall, "base": base}
    return Procedural("cup", params, np.array([r, r, hz]), body=body, thinnest=min(wall, base))


@family("bracket", "an L, T or U of bars united (in the x-z plane, as deep as drawn along y)",
        variant=(0, 2), depth=(0.3, 1.0), height=(0.6, 1.0), bar=(0.15, 0.3))
def _bracket(draw: Draws) -> Procedural:
    variant = int(draw.whole("variant"))
    depth, height, bar = draw("depth"), draw("height"), draw("bar")
    hy, hz = depth / 2, height / 2

    def bar_box(x0, x1, z0, z1):
        return Moved(Box(np.array([(x1 - x0) / 2, hy, (z1 - z0) / 2])), np.array([(x0 + x1) / 2, 0.0, (z0 + z1) / 2]))

    bottom = bar_box(-0.5, 0.5, -hz, -hz + bar)
    if variant == 0:  # L
        bars = (bottom, bar_box(-0.5, -0.5 + bar, -hz, hz))
    elif variant == 1:  # T
        bars = (bar_box(-0.5, 0.5, hz - bar, hz), bar_box(-bar / 2, bar / 2, -hz, hz))
    else:  # U
        bars = (bottom, bar_box(-0.5, -0.5 + bar, -hz, hz), bar_box(0.5 - bar, 0.5, -hz, hz))
    params = {"variant": variant, "depth": depth, "height": height, "bar": bar}
    return Procedural("bracket", params, np.array([0.5, hy, hz]), body=Union(bars), thinnest=bar)


@family("superquadric", "Barr's superellipsoid: from box-like (exponents near 0.3) through ellipsoids (1) to "
        "pinched (1.6)", semi_axes=(0.25, 0.5), e1=(0.3, 1.6), e2=(0.3, 1.6), proportions=(0.5, 1.0))
def _superquadric(draw: Draws) -> Procedural:
    b, c = draw("proportions", 2)
    axes = draw.rng.permutation(fit_largest(1.0, b, c)) / 2
    e1, e2 = draw("e1"), draw("e2")
    params = {"semi_axes": _floats(axes), "e1": e1, "e2": e2, "proportions": [float(b), float(c)]}
    return Procedural("superquadric", params, np.asarray(axes), body=Superquadric(np.asarray(axes), e1, e2),
                      thinnest=2 * float(axes.min()))


VASE_SAMPLES = 3  # profile points per span between control radii


@family("vase", "a solid of revolution of a random smooth profile, solid or hollowed from its mouth",
        controls=(4, 7), ratio=(0.8, 2.0), profile=(0.35, 1.0), mouth=(0.6, 1.0), hollow=(0, 1),
        wall=(0.12, 0.16), base=(0.12, 0.2))
def _vase(draw: Draws) -> Procedural:
    count = int(draw.whole("controls"))
    diameter, height = fit_largest(1.0, draw("ratio"))
    hollow = int(draw.whole("hollow"))
    profile = draw("profile", count)
    if hollow:
        profile[-1] = draw("mouth")  # a mouth wide enough to open into the cavity
    profile = profile / profile.max()  # the widest control point spans the diameter
    z = np.linspace(-height / 2, height / 2, count)
    fine_z = np.linspace(-height / 2, height / 2, VASE_SAMPLES * (count - 1) + 1)
    radii = PchipInterpolator(z, profile * diameter / 2)(fine_z)  # shape-preserving: no overshoot

    def polygon(top: float) -> Polygon:
        side = np.stack([radii, fine_z], axis=-1)
        rows = [[[0.0, -height / 2]], side]
        if top > height / 2:  # the mouth's radius goes on straight up (at the top itself: no edge of zero length)
            rows.append([[radii[-1], top]])
        return Polygon(np.concatenate([*rows, [[0.0, top]]]))

    outer = Revolved(polygon(height / 2))
    params = {"controls": count, "ratio": height / diameter, "profile": _floats(profile), "hollow": hollow}
    thinnest = 2 * float(radii.min())
    body = outer
    if hollow:
        wall, base = draw("wall"), draw("base")
        # The mouth's profile goes on straight up, so the region a wall inside the surface opens at the top.
        cavity = Intersection((Offset(Revolved(polygon(height / 2 + 1.0)), wall), _above(-height / 2 + base)))
        body = Cut(outer, (cavity,))
        params.update(wall=wall, base=base)
        thinnest = min(thinnest, wall, base)
    return Procedural("vase", params, np.array([diameter / 2, diameter / 2, height / 2]), body=body,
                      thinnest=thinnest)


@family("extrusion", "a random star-shaped polygon (often concave) extruded along z",
        sides=(5, 9), radii=(0.4, 1.0), jitter=(-0.3, 0.3), ratio=(0.25, 1.2), height=(0.2, 1.0))
def _extrusion(draw: Draws) -> Procedural:
    sides = int(draw.whole("sides"))
    radii, jitter = draw("radii", sides), draw("jitter", sides)
    angles = 2 * np.pi * (np.arange(sides) + jitter) / sides  # |jitter| < 0.5: still in order
    vertices = radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    centre = (low + high) / 2
    ratio = draw("ratio")
    planar = (high - low).max()
    scale = 1.0 / max(planar, ratio * planar)
    vertices = (vertices - centre) * scale
    half = np.array([*((high - low) * scale / 2), ratio * planar * scale / 2])
    # Star-shaped about the drawn centre: the polygon holds the disc out to its nearest edge line.
    star = -centre * scale
    edges = np.roll(vertices, -1, axis=0) - vertices
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=-1) / np.linalg.norm(edges, axis=-1, keepdims=True)
    inradius = float(np.abs(((vertices - star) * normals).sum(-1)).min())
    params = {"sides": sides, "radii": _floats(radii), "jitter": _floats(jitter), "ratio": ratio,
              "height": 2 * half[2]}
    return Procedural("extrusion", params, half, body=Extruded(Polygon(vertices), half[2]),
                      thinnest=min(2 * half[2], 2 * inradius))


@family("plate", "a thin flat plate, rectangular or round, sometimes with a hole through it",
        round=(0, 1), depth=(0.7, 1.0), thickness=(0.12, 0.16), hole=(0, 1), hole_radius=(0.03, 0.35),
        hole_centre=(-0.1, 0.1))
def _plate(draw: Draws) -> Procedural:
    round_, hole = int(draw.whole("round")), int(draw.whole("hole"))
    depth = 1.0 if round_ else draw("depth")
    thickness = draw("thickness")
    half = np.array([0.5, depth / 2, thickness / 2])
    body = _cylinder(0.5, half[2]) if round_ else Box(half)
    params = {"round": round_, "depth": depth, "thickness": thickness, "hole": hole}
    if hole:
        centre = draw("hole_centre", 2)
        # The rim left beside the hole is at least MIN_THICKNESS wide.
        radius = draw.rng.uniform(0.45, 0.9) * (half[1] - MIN_THICKNESS - np.linalg.norm(centre))
        body = Cut(body, (Moved(_cylinder(radius, 1.0), np.array([*centre, 0.0])),))
        params.update(hole_radius=radius, hole_centre=_floats(centre))
    return Procedural("plate", params, half, body=body, thinnest=thickness)


@family("rods", "round rods: a star of rods from one hub, or a bent wire through several points",
        variant=(0, 1), points=(3, 5), radius=(0.06, 0.09), corners=(-0.5, 0.5))
def _rods(draw: Draws) -> Procedural:
    variant, count = int(draw.whole("variant")), int(draw.whole("points"))
    radius = draw("radius")
    corners = draw("corners", (count, 3))
    low, high = corners.min(axis=0), corners.max(axis=0)
    corners = (corners - (low + high) / 2) * ((1.0 - 2 * radius) / (high - low).max())
    pairs = [(0, i) for i in range(1, count)] if variant == 0 else [(i, i + 1) for i in range(count - 1)]
    body = Union(tuple(Capsule(corners[i], corners[j], radius) for i, j in pairs))
    half = (corners.max(axis=0) - corners.min(axis=0)) / 2 + radius
    params = {"variant": variant, "points": count, "radius": radius, "corners": _floats(corners)}
    return Procedural("rods", params, half, body=body, thinnest=2 * radius)


@family("stool", "a seat (a square slab or a disc) on three or four round legs, upright or splayed, with or "
        "without rungs between them", round=(0, 1), legs=(3, 4), depth=(0.7, 1.0), height=(0.5, 1.0),
        thickness=(0.12, 0.16), radius=(0.06, 0.09), splay=(0.0, 0.15), phase=(0.0, 1.0), rungs=(0, 1),
        rung_height=(0.25, 0.6))
def _stool(draw: Draws) -> Procedural:
    round_ = int(draw.whole("round"))
    count = int(draw.whole("legs")) if round_ else 4  # a square seat stands on its four corners
    depth = 1.0 if round_ else draw("depth")
    height, thickness, radius = draw("height"), draw("thickness"), draw("radius")
    splay, rungs = draw("splay"), int(draw.whole("rungs"))
    # A splayed stool's seat shrinks so that its feet, pushed outwards by the same factor, stay within 1 x depth.
    shrink = 1.0 - 2.0 * splay
    under = height - thickness
    if round_:
        phase = draw("phase")
        angles = 2 * np.pi * (np.arange(count) + phase) / count
        tops = (0.5 * shrink - radius) * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        slab = _cylinder(0.5 * shrink, thickness / 2)
    else:
        corners = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # in turn round the seat
        tops = corners * (np.array([0.5, depth / 2]) * shrink - radius)
        slab = Box(np.array([0.5 * shrink, depth / 2 * shrink, thickness / 2]))
    seat = Moved(slab, np.array([0.0, 0.0, height - thickness / 2]))
    # Each leg's foot stands on the floor z = 0 (the capsule's end sphere touches it).
    feet = np.column_stack([tops / shrink, np.full(count, radius)])
    heads = np.column_stack([tops, np.full(count, under)])
    parts = [seat] + [Capsule(f, h, radius) for f, h in zip(feet, heads)]
    params = {"round": round_, "legs": count, "depth": depth, "height": height, "thickness": thickness,
              "radius": radius, "splay": splay, "rungs": rungs}
    if round_:
        params["phase"] = phase
    if rungs:
        at = draw("rung_height")
        joints = feet + at * (heads - feet)
        parts += [Capsule(joints[i], joints[(i + 1) % count], radius) for i in range(count)]
        params["rung_height"] = at
    ends = np.concatenate([feet, heads])
    low = np.minimum(ends.min(axis=0) - radius, [-0.5 * shrink, -depth / 2 * shrink, 0.0])
    high = np.maximum(ends.max(axis=0) + radius, [0.5 * shrink, depth / 2 * shrink, height])
    scale = 1.0 / (high - low).max()  # >= 1: every part lies within 1 x depth x height
    body = Moved(Union(tuple(parts)), -(low + high) / 2 * scale, scale=scale)
    return Procedural("stool", params, (high - low) * scale / 2, body=body,
                      thinnest=min(thickness, 2 * radius) * scale)


PART_KINDS = ("sphere", "box", "cylinder", "cone")


@family("assembly", "two or three separate solids (sphere, box, cylinder, cone) side by side on one floor",
        parts=(2, 3), part_kinds=(0, 3), sizes=(0.5, 1.0), aspects=(0.6, 1.4), gaps=(0.05, 0.25),
        shifts=(-0.2, 0.2))
def _assembly(draw: Draws) -> Procedural:
    count = int(draw.whole("parts"))
    kinds, sizes = draw.whole("part_kinds", count), draw("sizes", count)
    aspects, gaps, shifts = draw("aspects", (count, 2)), draw("gaps", count - 1), draw("shifts", count)
    parts, low, high, thinnest = [], np.full(3, np.inf), np.full(3, -np.inf), np.inf
    x = 0.0
    for i in range(count):
        s, (a1, a2) = sizes[i], aspects[i]
        kind = PART_KINDS[kinds[i]]
        if kind == "sphere":
            half = np.full(3, s / 2)
            part = _sphere(s / 2)
        elif kind == "box":
            half = np.array([s / 2, s * a2 / 2, s * a1 / 2])
            part = Box(half)
        elif kind == "cylinder":
            half = np.array([s / 2, s / 2, s * a1 / 2])
            part = _cylinder(s / 2, half[2])
        else:
            half = np.array([s / 2, s / 2, s * a1 / 2])
            part = Cone("part", {}, half)
        centre = np.array([x + half[0], shifts[i], half[2]])  # each stands on the floor z = 0
        parts.append(Moved(part, centre))
        low, high = np.minimum(low, centre - half), np.maximum(high, centre + half)
        thinnest = min(thinnest, 2 * half.min())
        x += 2 * half[0] + (gaps[i] if i < count - 1 else 0.0)
    scale = 1.0 / (high - low).max()
    body = Moved(Union(tuple(parts)), -(low + high) / 2 * scale, scale=scale)
    params = {"parts": count, "part_kinds": _floats(kinds), "sizes": _floats(sizes), "aspects": _floats(aspects),
              "gaps": _floats(gaps), "shifts": _floats(shifts)}
    return Procedural("assembly", params, (high - low) * scale / 2, body=body, thinnest=thinnest * scale)

