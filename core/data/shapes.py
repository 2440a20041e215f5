"""The shape kinds: the eight, drawn here, and the procedural families (:mod:`.procedural`).

Each shape is centred on its bounding box, has its largest dimension close to 1 and, in its
canonical pose, stands upright along +z (a cone's apex and a pyramid's apex point up, a torus
lies flat). They are made of the solids of :mod:`.solids`.
"""

from __future__ import annotations

import numpy as np

from ..config.data import KNOWN_KINDS
from .procedural import FAMILIES, random_procedural
from .solids import Cone, Cylinder, Ellipsoid, Polytope, Shape, Torus, fit_largest, prism, pyramid


def random_shape(kind: str, rng: np.random.Generator) -> Shape:
    """A shape of ``kind`` with random proportions in ranges that keep it recognisable and thick
    enough (no part thinner than about a fifth of its size) to survive voxelisation at 32^3.
    The procedural families' kinds are drawn by :mod:`.procedural`."""
    if kind == "cube":
        normals = np.concatenate([np.eye(3), -np.eye(3)])
        return Polytope("cube", {"side": 1.0}, np.full(3, 0.5), normals=normals, offsets=np.full(6, 0.5))
    if kind == "sphere":
        return Ellipsoid("sphere", {"radius": 0.5}, np.full(3, 0.5))
    if kind == "ellipsoid":
        a, b, c = fit_largest(1.0, rng.uniform(0.45, 0.8), rng.uniform(0.3, 0.65))
        axes = rng.permutation([a, b, c]) / 2
        return Ellipsoid("ellipsoid", {"semi_axes": [float(x) for x in axes]}, np.asarray(axes))
    if kind == "cylinder":
        diameter, height = fit_largest(1.0, rng.uniform(0.5, 2.0))
        return Cylinder("cylinder", {"radius": diameter / 2, "height": height},
                        np.array([diameter / 2, diameter / 2, height / 2]))
    if kind == "cone":
        diameter, height = fit_largest(1.0, rng.uniform(0.8, 1.8))
        return Cone("cone", {"radius": diameter / 2, "height": height},
                    np.array([diameter / 2, diameter / 2, height / 2]))
    if kind == "torus":
        ratio = rng.uniform(0.33, 0.5)
        major = 0.5 / (1.0 + ratio)
        minor = major * ratio
        return Torus("torus", {"major_radius": major, "minor_radius": minor},
                     np.array([major + minor, major + minor, minor]))
    if kind == "pyramid":
        return pyramid(*fit_largest(1.0, rng.uniform(0.8, 1.0), rng.uniform(0.6, 1.4)))
    if kind == "prism":
        return prism(*fit_largest(1.0, rng.uniform(1.0, 2.0), rng.uniform(0.6, 1.2)))
    if kind in FAMILIES:
        return random_procedural(kind, rng)
    raise ValueError(f"unknown shape kind {kind!r}; known: {', '.join(KNOWN_KINDS)}")
