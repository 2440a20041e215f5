"""The solids the shape kinds are made of, as signed distance functions in a local frame.

Each solid is centred on its bounding box. The SDFs take points ``[..., 3]`` and return ``[...]``;
negative inside. They are exact or a lower bound of the true distance with Lipschitz constant <= 1,
which is what sphere tracing needs to never step through the surface.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Shape:
    kind: str
    params: dict[str, float]
    half_extents: np.ndarray  # the local axis-aligned bounding box, centred on the origin

    def sdf(self, p: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    @property
    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half_extents))

    def gradient(self, p: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Central-difference gradient of the SDF (the outward normal on the surface, unnormalised)."""
        g = np.empty(p.shape, dtype=np.float64)
        for axis in range(3):
            step = np.zeros(3)
            step[axis] = h
            g[..., axis] = self.sdf(p + step) - self.sdf(p - step)
        return g / (2 * h)

    def intersect(self, origins: np.ndarray, direction: np.ndarray) -> np.ndarray | None:
        """Distances along ``direction`` (``[3]`` for all rays, or ``[N, 3]``) to the first hit of each
        ray (inf: a miss), where a closed form exists; None where the renderer must sphere-trace the SDF."""
        return None

    def project(self, p: np.ndarray, iterations: int = 4) -> np.ndarray:
        """Move points onto the surface by Newton steps along the gradient."""
        for _ in range(iterations):
            g = self.gradient(p)
            p = p - (self.sdf(p) / np.maximum((g * g).sum(-1), 1e-12))[..., None] * g
        return p


def _length2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(a * a + b * b)


@dataclass
class Ellipsoid(Shape):
    def sdf(self, p):
        # Inigo Quilez's bound k0 (k0 - 1) / k1: exact on the surface and to first order near it,
        # which keeps sphere tracing and the Newton projection accurate.
        r = self.half_extents
        k0 = np.linalg.norm(p / r, axis=-1)
        k1 = np.maximum(np.linalg.norm(p / (r * r), axis=-1), 1e-12)
        return k0 * (k0 - 1.0) / k1

    def intersect(self, origins, direction):
        # In coordinates scaled by the semi-axes the ellipsoid is the unit sphere.
        o, d = origins / self.half_extents, direction / self.half_extents
        a, b = ((d * d).sum(-1), (o * d).sum(-1)) if d.ndim == 2 else (d @ d, o @ d)
        disc = b * b - a * ((o * o).sum(-1) - 1.0)
        root = np.sqrt(np.maximum(disc, 0.0))
        near, far = (-b - root) / a, (-b + root) / a
        return np.where((disc >= 0) & (far > 0), np.maximum(near, 0.0), np.inf)


@dataclass
class Cylinder(Shape):
    def sdf(self, p):
        radius, half_h = self.half_extents[0], self.half_extents[2]
        dx = _length2(p[..., 0], p[..., 1]) - radius
        dz = np.abs(p[..., 2]) - half_h
        return np.minimum(np.maximum(dx, dz), 0.0) + _length2(np.maximum(dx, 0.0), np.maximum(dz, 0.0))


@dataclass
class Cone(Shape):
    def sdf(self, p):
        # Quilez's exact capped cone with a zero top radius, in the (radial, z) half plane.
        radius, h = self.half_extents[0], self.half_extents[2]
        qx = _length2(p[..., 0], p[..., 1])
        qy = p[..., 2]
        cax = qx - np.minimum(qx, np.where(qy < 0.0, radius, 0.0))
        cay = np.abs(qy) - h
        k2x, k2y = -radius, 2.0 * h
        t = np.clip(((0.0 - qx) * k2x + (h - qy) * k2y) / (k2x * k2x + k2y * k2y), 0.0, 1.0)
        cbx = qx + k2x * t
        cby = qy - h + k2y * t
        sign = np.where((cbx < 0.0) & (cay < 0.0), -1.0, 1.0)
        return sign * np.sqrt(np.minimum(cax * cax + cay * cay, cbx * cbx + cby * cby))


@dataclass
class Torus(Shape):
    def sdf(self, p):
        major, minor = self.params["major_radius"], self.params["minor_radius"]
        return _length2(_length2(p[..., 0], p[..., 1]) - major, p[..., 2]) - minor


@dataclass
class Polytope(Shape):
    """A convex polytope as the intersection of half spaces ``n . p <= d``.

    The largest plane distance is exact inside and a lower bound outside, enough for tracing.
    """

    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def sdf(self, p):
        return (p @ self.normals.T - self.offsets).max(axis=-1)

    def intersect(self, origins, direction):
        # Slab method: the ray is inside between the last plane it enters and the first it leaves.
        # Sphere tracing would crawl along the silhouette, where the plane bound is loose.
        along = direction @ self.normals.T if direction.ndim == 2 else self.normals @ direction
        gap = self.offsets - origins @ self.normals.T  # >= 0 on the inner side of each plane
        with np.errstate(divide="ignore", invalid="ignore"):
            t = gap / along
        entering, leaving = along < 0, along > 0
        t_in = np.where(entering, t, -np.inf).max(axis=-1)
        t_out = np.where(leaving, t, np.inf).min(axis=-1)
        parallel_outside = ((along == 0) & (gap < 0)).any(axis=-1)
        hit = (t_in <= t_out) & (t_out > 0) & ~parallel_outside
        return np.where(hit, np.maximum(t_in, 0.0), np.inf)


def _planes_through(points_on: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = normals / np.linalg.norm(normals, axis=-1, keepdims=True)
    return n, (n * points_on).sum(-1)


def pyramid(width: float, depth: float, height: float) -> Polytope:
    """A rectangular base at z = -height/2 and its apex at z = +height/2."""
    hx, hy, hz = width / 2, depth / 2, height / 2
    normals = np.array([[0, 0, -1], [height, 0, hx], [-height, 0, hx], [0, height, hy], [0, -height, hy]], float)
    on = np.array([[0, 0, -hz], [hx, 0, -hz], [-hx, 0, -hz], [0, hy, -hz], [0, -hy, -hz]], float)
    n, d = _planes_through(on, normals)
    params = {"width": width, "depth": depth, "height": height}
    return Polytope("pyramid", params, np.array([hx, hy, hz]), normals=n, offsets=d)


def prism(width: float, length: float, height: float) -> Polytope:
    """A triangular prism: an isosceles triangle in the x-z plane (apex up) extruded along y."""
    hx, hy, hz = width / 2, length / 2, height / 2
    normals = np.array([[0, 0, -1], [height, 0, hx], [-height, 0, hx], [0, 1, 0], [0, -1, 0]], float)
    on = np.array([[0, 0, -hz], [hx, 0, -hz], [-hx, 0, -hz], [0, hy, 0], [0, -hy, 0]], float)
    n, d = _planes_through(on, normals)
    params = {"width": width, "length": length, "height": height}
    return Polytope("prism", params, np.array([hx, hy, hz]), normals=n, offsets=d)


def fit_largest(*dims: float) -> list[float]:
    """Scale dimensions so that the largest is 1: proportions are random, size is the pose's job."""
    top = max(dims)
    return [float(d / top) for d in dims]
