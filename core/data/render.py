"""Rendering of a shape's views by sphere tracing its SDF (a mesh's by casting rays at its
triangles): the five orthographic views of docs/conventions.md, or any camera.

One ray per pixel centre: for the five views cast from the camera's face of the cube along the
view's direction, for a pinhole camera from its centre through the pixel.
The hit pixels are the mask; their colour is a solid texture of the local hit point (so a
pattern is the same object seen from every side), lit by a diffuse light plus ambient, and
composited on a random background.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import cv2
import numpy as np

from ..config.data import BACKGROUND_KINDS as BACKGROUNDS
from ..contracts.cameras import Camera
from ..contracts.geometry import VIEWS
from .pose import Pose
from .raycast import first_hits
from .shapes import Shape

PATTERNS: tuple[str, ...] = ("plain", "stripes", "checks", "bands")

HIT_EPS = 1e-4  # local units: the object's largest side is about 1
GRAZE_EPS = 1e-3  # a ray that ends its steps this close to the surface touches it
MAX_STEPS = 96


@dataclass(frozen=True)
class Appearance:
    colours: tuple[tuple[float, float, float], tuple[float, float, float]]  # RGB in [0, 1]
    pattern: str
    pattern_axis: tuple[float, float, float]  # local frame
    pattern_frequency: float
    light: tuple[float, float, float]  # world direction towards the light
    ambient: float
    background: str

    def to_json(self) -> dict:
        return {
            "colours": [[round(c, 6) for c in colour] for colour in self.colours],
            "pattern": self.pattern,
            "pattern_axis": [round(a, 6) for a in self.pattern_axis],
            "pattern_frequency": round(self.pattern_frequency, 6),
            "light": [round(a, 6) for a in self.light],
            "ambient": round(self.ambient, 6),
        }


def _random_colour(rng: np.random.Generator, saturation=(0.3, 1.0), value=(0.45, 1.0)) -> tuple[float, float, float]:
    return colorsys.hsv_to_rgb(rng.random(), rng.uniform(*saturation), rng.uniform(*value))


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_appearance(rng: np.random.Generator) -> Appearance:
    light = _unit(rng)
    light[2] = abs(light[2])  # light from above the horizon, as in most photographs
    return Appearance(
        colours=(_random_colour(rng), _random_colour(rng)),
        pattern=str(rng.choice(PATTERNS)),
        pattern_axis=tuple(float(a) for a in _unit(rng)),
        pattern_frequency=float(rng.uniform(3.0, 8.0)),
        light=tuple(float(a) for a in light),
        ambient=float(rng.uniform(0.25, 0.45)),
        background=str(rng.choice(BACKGROUNDS)),
    )


def view_rays(view: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """World origins ``[size * size, 3]`` (pixel centres on the camera's face of the cube, row
    major) and the common unit direction ``[3]`` of the orthographic view."""
    v = VIEWS[view]
    centres = (np.arange(size) + 0.5) / size - 0.5  # world offsets of the pixel centres
    rows, cols = np.meshgrid(centres, centres, indexing="ij")
    origins = np.empty((size, size, 3))
    origins[..., v.col_axis] = v.col_sign * cols
    origins[..., v.row_axis] = v.row_sign * rows
    origins[..., v.depth_axis] = -0.5 * v.depth_sign
    direction = np.zeros(3)
    direction[v.depth_axis] = v.depth_sign
    return origins.reshape(-1, 3), direction


def trace(shape: Shape, pose: Pose, origins: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sphere-trace rays (world) against the posed shape: one ``direction`` ``[3]`` for all (an
    orthographic view) or one per ray ``[N, 3]`` (a pinhole camera). Returns the hit flags ``[N]``
    and the local hit points ``[n_hits, 3]`` in the order of the hit rays."""
    q0 = pose.to_local(origins)
    d = pose.direction_to_local(direction)
    per_ray = d.ndim == 2
    closed = shape.intersect(q0, d)
    if closed is not None:
        hit = np.isfinite(closed)
        return hit, q0[hit] + closed[hit, None] * (d[hit] if per_ray else d)
    # Only rays through the bounding sphere can hit; they start where they enter it.
    radius = shape.bounding_radius * 1.001 + 1e-3
    b = (q0 * d).sum(-1) if per_ray else q0 @ d
    disc = b * b - ((q0 * q0).sum(-1) - radius * radius)
    idx = np.flatnonzero(disc > 0)
    root = np.sqrt(disc[idx])
    tau = np.maximum(-b[idx] - root, 0.0)
    t_exit = -b[idx] + root
    start = q0[idx]
    dirs = d[idx] if per_ray else d
    hit = np.zeros(len(origins), dtype=bool)
    points = np.zeros((len(origins), 3))
    for _ in range(MAX_STEPS):
        p = start + tau[:, None] * dirs
        dist = shape.sdf(p)
        done = dist < HIT_EPS
        hit[idx[done]] = True
        points[idx[done]] = p[done]
        tau = tau + dist
        going = ~done & (tau < t_exit)
        idx, tau, t_exit, start, last_p, last_dist = (
            idx[going],
            tau[going],
            t_exit[going],
            start[going],
            p[going],
            dist[going],
        )
        if per_ray:
            dirs = dirs[going]
        if not len(idx):
            break
    else:
        grazed = last_dist < GRAZE_EPS
        hit[idx[grazed]] = True
        points[idx[grazed]] = last_p[grazed]
    return hit, points[hit]


def _surface_colour(local: np.ndarray, look: Appearance) -> np.ndarray:
    axis = np.asarray(look.pattern_axis)
    if look.pattern == "plain":
        second = np.zeros(len(local), dtype=bool)
    elif look.pattern == "stripes":
        second = np.floor(local @ axis * 2 * look.pattern_frequency).astype(int) % 2 == 1
    elif look.pattern == "checks":
        second = np.floor(local * look.pattern_frequency).astype(int).sum(-1) % 2 == 1
    else:  # bands: two tones split by a plane through the object
        second = local @ axis > 0.0
    return np.where(second[:, None], np.asarray(look.colours[1]), np.asarray(look.colours[0]))


def shade(shape: Shape, pose: Pose, local: np.ndarray, look: Appearance) -> np.ndarray:
    """RGB in [0, 1] ``[n, 3]`` of local surface points."""
    return lit(local, shape.gradient(local) @ pose.rotation.T, look)


def lit(local: np.ndarray, normal: np.ndarray, look: Appearance) -> np.ndarray:
    """RGB in [0, 1] ``[n, 3]`` of surface points: their solid texture at the local points, lit along the
    world normals ``[n, 3]`` (any length)."""
    normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    diffuse = np.clip(normal @ np.asarray(look.light), 0.0, 1.0)
    light = look.ambient + (1.0 - look.ambient) * diffuse
    return _surface_colour(local, look) * light[:, None]


def background(kind: str, size: int, rng: np.random.Generator) -> np.ndarray:
    """A random background ``[size, size, 3]`` float RGB in [0, 1] of the given kind."""
    c0, c1 = (
        np.asarray(_random_colour(rng, (0.0, 0.8), (0.2, 1.0))),
        np.asarray(_random_colour(rng, (0.0, 0.8), (0.2, 1.0))),
    )
    if kind == "flat":
        return np.broadcast_to(c0, (size, size, 3)).copy()
    yy, xx = np.meshgrid(np.linspace(0, 1, size), np.linspace(0, 1, size), indexing="ij")
    angle = rng.uniform(0, np.pi)
    along = xx * np.cos(angle) + yy * np.sin(angle)
    if kind == "gradient":
        w = (along - along.min()) / max(np.ptp(along), 1e-9)
    elif kind == "stripes":
        w = (np.floor(along * rng.uniform(4, 16)) % 2).astype(float)
    elif kind == "checks":
        across = -xx * np.sin(angle) + yy * np.cos(angle)
        cells = rng.uniform(4, 14)
        w = ((np.floor(along * cells) + np.floor(across * cells)) % 2).astype(float)
    elif kind == "noise":
        w = _smooth_noise(rng, size, int(rng.integers(3, 12)))
    elif kind == "texture":
        # A photo-like clutter: fractal noise over several octaves, plus fine grain.
        w = sum(_smooth_noise(rng, size, 2**o * 3) * 0.5**o for o in range(5))
        w = (w - w.min()) / max(np.ptp(w), 1e-9)
        w = np.clip(w + rng.normal(0, 0.04, w.shape), 0, 1)
    else:
        raise ValueError(f"unknown background kind {kind!r}; known: {', '.join(BACKGROUNDS)}")
    return c0 + w[..., None] * (c1 - c0)


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    coarse = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).astype(np.float64)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def render_view(
    shape: Shape, pose: Pose, look: Appearance, view: str, size: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The RGB image ``[size, size, 3]`` uint8 and the mask ``[size, size]`` uint8 (255 = object)
    of one of the conventions' five views."""
    return _rendered(shape, pose, look, *view_rays(view, size), size, rng)


def render_camera(shape: Shape, pose: Pose, look: Appearance, camera: Camera,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_view` through any square camera: one ray per pixel centre."""
    if camera.width != camera.height:
        raise ValueError(f"the renderer draws square images, got a {camera.width}x{camera.height} camera")
    return _rendered(shape, pose, look, *camera.rays(), camera.width, rng)


def render_mesh(triangles: np.ndarray, closed: bool, pose: Pose, look: Appearance, camera: Camera,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_camera` of a mesh, its ``triangles`` ``[F, 3, 3]`` placed in the world by ``pose``
    (whose local frame carries the solid texture; ``closed``: they bound a solid, facing outwards): one
    ray per pixel centre, each face lit flat on the side its ray meets (an open mesh's inside is lit as
    its outside)."""
    if camera.width != camera.height:
        raise ValueError(f"the renderer draws square images, got a {camera.width}x{camera.height} camera")
    face, points, directions = first_hits(camera, triangles, closed)
    hit = face >= 0
    corners = triangles[face[hit]]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals *= np.where((normals * directions).sum(-1) > 0, -1.0, 1.0)[:, None]
    return composite(hit, lit(pose.to_local(points), normals, look), look, camera.width, rng)


def _rendered(shape: Shape, pose: Pose, look: Appearance, origins: np.ndarray, direction: np.ndarray, size: int,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    hit, local = trace(shape, pose, origins, direction)
    return composite(hit, shade(shape, pose, local, look), look, size, rng)


def composite(hit: np.ndarray, colours: np.ndarray, look: Appearance, size: int,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The uint8 image and mask of a square view: its hit pixels (``hit``, ``[size * size]`` row major)
    take ``colours`` ``[n_hits, 3]``, the others the look's background, drawn from ``rng``."""
    image = background(look.background, size, rng).reshape(-1, 3)
    image[hit] = colours
    mask = np.where(hit, 255, 0).astype(np.uint8).reshape(size, size)
    return to_uint8(image.reshape(size, size, 3)), mask
