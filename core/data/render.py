"""Rendering of a shape's views by sphere tracing its SDF (a mesh's by casting rays at its
triangles): the five orthographic views of docs/conventions.md, or any camera.

One ray per pixel centre: for the five views cast from the camera's face of the cube along the
view's direction, for a pinhole camera from its centre through the pixel.
The hit pixels are the mask; their colour is a solid texture of the local hit point (so a
pattern is the same object seen from every side), lit by a diffuse light plus ambient, and
composited on a random background.

That is the ``shaded`` appearance, the generator's own look. The others (docs/shapes.md, appearances)
restyle it (:func:`sample_look`): flat colours, solid textures, several lights with specular highlights,
backgrounds the generator never draws. The base look and its backgrounds are drawn from the sample's
stream under every appearance, and a restyling draws from a stream of its own, so what is drawn after the
views (the voxels, the surface points) is the same whatever the appearance; masks never depend on it.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..config.data import APPEARANCES, DEFAULT_APPEARANCE, MIXED_APPEARANCES, OTHER_BACKGROUND_KINDS
from ..config.data import BACKGROUND_KINDS as BACKGROUNDS
from ..contracts.cameras import Camera
from ..contracts.geometry import VIEWS
from .pose import Pose
from .raycast import first_hits
from .solids import Shape

PATTERNS: tuple[str, ...] = ("plain", "stripes", "checks", "bands")
TEXTURES: tuple[str, ...] = ("noise", "marble", "dots")  # the textured appearance's solid textures
APPEARANCE_STREAM = 1  # a restyling draws from np.random.default_rng([seed, index, APPEARANCE_STREAM])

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
    # What an appearance other than shaded restyles (the defaults are the shaded look's):
    style: str = DEFAULT_APPEARANCE
    lit: bool = True  # False: the surface colour as it is, no light at all (flat colours)
    # (world direction towards the light, RGB intensity) of each light; none: ``light``, of 1 - ambient
    lights: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    specular: float = 0.0  # Blinn-Phong highlights: their strength and exponent
    shininess: float = 1.0
    texture_seed: int = 0  # the lattice of the noise, marble and dots textures

    def to_json(self) -> dict:
        out = {
            "colours": [[round(c, 6) for c in colour] for colour in self.colours],
            "pattern": self.pattern,
            "pattern_axis": [round(a, 6) for a in self.pattern_axis],
            "pattern_frequency": round(self.pattern_frequency, 6),
            "light": [round(a, 6) for a in self.light],
            "ambient": round(self.ambient, 6),
        }
        if self.style == DEFAULT_APPEARANCE:  # the shaded samples' meta.json as before appearances existed
            return out
        return {**out, "appearance": self.style, "lit": self.lit,
                "lights": [{"direction": _round(d), "colour": _round(c)} for d, c in self.lights],
                "specular": round(self.specular, 6), "shininess": round(self.shininess, 6),
                "texture_seed": self.texture_seed}


def _round(values) -> list[float]:
    return [round(float(v), 6) for v in values]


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


def _studio_lights(rng: np.random.Generator):
    """Two to four lights from any side (below too), near-white, of one total intensity about 1."""
    count = int(rng.integers(2, 5))
    weights = rng.uniform(0.5, 1.0, count)
    weights *= rng.uniform(0.9, 1.3) / weights.sum()
    return tuple((tuple(float(a) for a in _unit(rng)),
                  tuple(float(w * c) for c in colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.0, 0.25), 1.0)))
                 for w in weights)


def restyle(name: str, look: Appearance, grounds: list[np.ndarray], rng: np.random.Generator
            ) -> tuple[Appearance, list[np.ndarray]]:
    """The base ``look`` and its views' backgrounds (``grounds``) restyled as the appearance ``name``
    says, its draws from ``rng``: ``flat``, one colour, unlit; ``textured``, a solid texture (noise,
    marble, dots) of two colours, lit as shaded; ``studio``, several lights with specular highlights and
    little ambient, so what faces away from every light is dark (self-shadowing by the light term: no
    part casts a shadow on another); ``foreign``, one colour under studio lights, on backgrounds the
    generator never draws."""
    if name == "shaded":
        return look, grounds
    if name == "flat":
        return replace(look, style=name, pattern="plain", lit=False), grounds
    if name == "textured":
        return replace(look, style=name, pattern=str(rng.choice(TEXTURES)),
                       pattern_frequency=float(rng.uniform(3.0, 8.0)),
                       texture_seed=int(rng.integers(2**31))), grounds
    studio = replace(look, style=name, lights=_studio_lights(rng), ambient=float(rng.uniform(0.02, 0.08)),
                     specular=float(rng.uniform(0.3, 0.8)), shininess=float(rng.uniform(8.0, 64.0)))
    if name == "studio":
        return studio, grounds
    if name == "foreign":
        kind = str(rng.choice(OTHER_BACKGROUND_KINDS))
        size = len(grounds[0])
        return (replace(studio, pattern="plain", background=kind),
                [background(kind, size, rng) for _ in grounds])
    raise ValueError(f"unknown appearance {name!r}; known: {', '.join(APPEARANCES)}, mix")


def sample_look(rng: np.random.Generator, appearance: str, seed: int, index: int, views: int, size: int
                ) -> tuple[Appearance, list[np.ndarray]]:
    """Sample ``index``'s look and the backgrounds of its ``views`` views (``[size, size, 3]`` each), in
    the ``appearance`` (``mix``: one of MIXED_APPEARANCES, drawn per sample). The base look and its
    backgrounds come from the sample's stream ``rng`` whatever the appearance; the restyling from its own."""
    look = random_appearance(rng)
    grounds = [background(look.background, size, rng) for _ in range(views)]
    if appearance == DEFAULT_APPEARANCE:
        return look, grounds
    own = np.random.default_rng([seed, index, APPEARANCE_STREAM])
    name = str(own.choice(MIXED_APPEARANCES)) if appearance == "mix" else appearance
    return restyle(name, look, grounds, own)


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
    if look.pattern in TEXTURES:
        w = _texture(local, look)
        c0, c1 = np.asarray(look.colours[0]), np.asarray(look.colours[1])
        return c0 + w[:, None] * (c1 - c0)
    if look.pattern == "plain":
        second = np.zeros(len(local), dtype=bool)
    elif look.pattern == "stripes":
        second = np.floor(local @ axis * 2 * look.pattern_frequency).astype(int) % 2 == 1
    elif look.pattern == "checks":
        second = np.floor(local * look.pattern_frequency).astype(int).sum(-1) % 2 == 1
    else:  # bands: two tones split by a plane through the object
        second = local @ axis > 0.0
    return np.where(second[:, None], np.asarray(look.colours[1]), np.asarray(look.colours[0]))


def _value_noise(points: np.ndarray, cells: float, seed: int) -> np.ndarray:
    """Smooth 3D value noise in [0, 1] at local ``points`` ``[n, 3]``: random values on a lattice of
    ``cells`` per unit, blended between the eight corners by smoothstep weights."""
    count = int(np.ceil(2 * cells)) + 2
    lattice = np.random.default_rng(seed).random((count, count, count))
    q = (np.clip(points, -1.0, 1.0) + 1.0) * cells
    base = np.minimum(np.floor(q).astype(int), count - 2)
    f = q - base
    f = f * f * (3 - 2 * f)
    out = np.zeros(len(points))
    for corner in np.ndindex(2, 2, 2):
        c = np.asarray(corner)
        weight = np.prod(np.where(c, f, 1 - f), axis=-1)
        out += weight * lattice[tuple((base + c).T)]
    return out


def _texture(local: np.ndarray, look: Appearance) -> np.ndarray:
    """The weight of the second colour ``[n]`` in [0, 1] of a solid texture (TEXTURES) at local points."""
    frequency = look.pattern_frequency
    if look.pattern == "noise":  # blotches
        return np.clip((_value_noise(local, frequency, look.texture_seed) - 0.5) * 3 + 0.5, 0.0, 1.0)
    if look.pattern == "marble":  # veins: stripes bent by noise
        turbulence = 4.0 * _value_noise(local, frequency / 2, look.texture_seed)
        return 0.5 + 0.5 * np.sin(2 * np.pi * frequency * (local @ np.asarray(look.pattern_axis)) + turbulence)
    # dots: a ball in each cell of a lattice
    cell = local * frequency - np.floor(local * frequency) - 0.5
    return (np.linalg.norm(cell, axis=-1) < 0.3).astype(float)


def shade(shape: Shape, pose: Pose, local: np.ndarray, look: Appearance, direction: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] ``[n, 3]`` of local surface points, seen along the world ray ``direction`` (``[3]``,
    or ``[n, 3]``: one per point)."""
    return lit(local, shape.gradient(local) @ pose.rotation.T, look, direction)


def lit(local: np.ndarray, normal: np.ndarray, look: Appearance, direction: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] ``[n, 3]`` of surface points: their solid texture at the local points, lit along the
    world normals ``[n, 3]`` (any length) and seen along the world ray ``direction`` (``[3]`` or ``[n, 3]``,
    unit; the highlights need it). Each light adds its diffuse term (and a Blinn-Phong highlight) where the
    surface faces it; no shadow is cast."""
    colour = _surface_colour(local, look)
    if not look.lit:
        return colour
    normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    if not look.lights:  # the shaded look: one white light
        diffuse = np.clip(normal @ np.asarray(look.light), 0.0, 1.0)
        light = look.ambient + (1.0 - look.ambient) * diffuse
        return colour * light[:, None]
    light, highlight = np.full((len(local), 3), look.ambient), np.zeros((len(local), 3))
    for towards, intensity in look.lights:
        towards, intensity = np.asarray(towards), np.asarray(intensity)
        light += np.clip(normal @ towards, 0.0, 1.0)[:, None] * intensity
        half = towards - direction
        half = half / np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
        facing = (normal @ towards > 0)[:, None]
        highlight += facing * np.clip((normal * half).sum(-1), 0.0, 1.0)[:, None] ** look.shininess * intensity
    return np.clip(colour * light + look.specular * highlight, 0.0, 1.0)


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
    elif kind == "horizon":  # a floor and a sky, split by a tilted line below the middle
        c2 = np.asarray(_random_colour(rng, (0.0, 0.6), (0.5, 1.0)))
        across = yy - 0.5 - rng.uniform(-0.1, 0.25) - (xx - 0.5) * np.tan(rng.uniform(-0.3, 0.3))
        floor = across > 0
        w = np.where(floor, 1.0 - across, 0.0)[..., None]
        sky = c2 + (1 - yy[..., None]) * 0.3 * (1 - c2)
        return np.where(floor[..., None], c0 + w * (c1 - c0), sky)
    elif kind == "blobs":  # soft discs of several colours over a ground
        image = np.broadcast_to(c0, (size, size, 3)).copy()
        for _ in range(int(rng.integers(3, 9))):
            centre, radius = rng.random(2), rng.uniform(0.08, 0.35)
            colour = np.asarray(_random_colour(rng, (0.2, 1.0), (0.2, 1.0)))
            d = np.hypot(xx - centre[0], yy - centre[1]) / radius
            alpha = np.clip(1.5 - d, 0.0, 1.0)[..., None]
            image = image * (1 - alpha) + colour * alpha
        return image
    elif kind == "radial":  # a vignette: rings out from an off-centre point
        centre = rng.uniform(0.2, 0.8, 2)
        w = np.clip(np.hypot(xx - centre[0], yy - centre[1]) * rng.uniform(1.0, 2.0), 0, 1)
    elif kind == "texture":
        # A photo-like clutter: fractal noise over several octaves, plus fine grain.
        w = sum(_smooth_noise(rng, size, 2**o * 3) * 0.5**o for o in range(5))
        w = (w - w.min()) / max(np.ptp(w), 1e-9)
        w = np.clip(w + rng.normal(0, 0.04, w.shape), 0, 1)
    else:
        raise ValueError(f"unknown background kind {kind!r}; known: {', '.join(BACKGROUNDS + OTHER_BACKGROUND_KINDS)}")
    return c0 + w[..., None] * (c1 - c0)


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    coarse = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).astype(np.float64)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def render_view(shape: Shape, pose: Pose, look: Appearance, view: str, ground: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The RGB image and the mask (255 = object), uint8, of one of the conventions' five views, of the size of
    its background ``ground`` (float RGB ``[size, size, 3]``, :func:`background`)."""
    return _rendered(shape, pose, look, *view_rays(view, len(ground)), ground)


def render_camera(shape: Shape, pose: Pose, look: Appearance, camera: Camera, ground: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_view` through any square camera (of its background's size): one ray per pixel centre."""
    _check_square(camera, ground)
    return _rendered(shape, pose, look, *camera.rays(), ground)


def render_mesh(triangles: np.ndarray, closed: bool, pose: Pose, look: Appearance, camera: Camera,
                ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_camera` of a mesh, its ``triangles`` ``[F, 3, 3]`` placed in the world by ``pose``
    (whose local frame carries the solid texture; ``closed``: they bound a solid, facing outwards): one
    ray per pixel centre, each face lit flat on the side its ray meets (an open mesh's inside is lit as
    its outside)."""
    _check_square(camera, ground)
    face, points, directions = first_hits(camera, triangles, closed)
    hit = face >= 0
    corners = triangles[face[hit]]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals *= np.where((normals * directions).sum(-1) > 0, -1.0, 1.0)[:, None]
    return composite(hit, lit(pose.to_local(points), normals, look, directions), ground)


def _check_square(camera: Camera, ground: np.ndarray) -> None:
    if camera.width != camera.height:
        raise ValueError(f"the renderer draws square images, got a {camera.width}x{camera.height} camera")
    if camera.width != len(ground):
        raise ValueError(f"a {camera.width}-pixel camera needs a background of its size, got {len(ground)} pixels")


def _rendered(shape: Shape, pose: Pose, look: Appearance, origins: np.ndarray, direction: np.ndarray,
              ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    hit, local = trace(shape, pose, origins, direction)
    return composite(hit, shade(shape, pose, local, look, direction[hit] if direction.ndim == 2 else direction),
                     ground)


def composite(hit: np.ndarray, colours: np.ndarray, ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The uint8 image and mask of a square view: its hit pixels (``hit``, ``[size * size]`` row major)
    take ``colours`` ``[n_hits, 3]``, the others the background ``ground`` (float RGB ``[size, size, 3]``)."""
    size = len(ground)
    image = ground.reshape(-1, 3).copy()
    image[hit] = colours
    mask = np.where(hit, 255, 0).astype(np.uint8).reshape(size, size)
    return to_uint8(image.reshape(size, size, 3)), mask
