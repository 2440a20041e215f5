"""The generator's camera rigs: the cameras each sample is rendered through.

- ``orthographic5``: the conventions' five views (their table; nothing is stored per sample).
- ``r2n2``: perspective views drawn per sample as 3D-R2N2 drew its renderings: azimuth uniform in
  [0, 360), elevation in [25, 30] degrees, distance ratio in [0.65, 0.95] (times R2N2_DISTANCE, the
  cube's side being the grid's), Blender's default lens, the principal point at the image centre.
- ``sphere``: N views spread evenly over a sphere around the cube (a Fibonacci lattice), looking at
  its centre, the same for every sample.

A sample's cameras come from their own random stream, ``(seed, index, RIG_STREAM)``, so adding a rig
left the other draws (shape, pose, look, backgrounds) as they were.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
import torch

from ..config.data import DataSpec, RigSpec
from ..contracts.cameras import R2N2_DISTANCE, Camera, cameras_tensor, pinhole, r2n2_camera
from ..contracts.geometry import VIEWS

RIG_STREAM = 1
R2N2_AZIMUTH, R2N2_ELEVATION, R2N2_RATIO = (0.0, 360.0), (25.0, 30.0), (0.65, 0.95)


def rig_cameras(rig: RigSpec, views: tuple[str, ...], size: int, seed: int,
                index: int) -> Optional[dict[str, Camera]]:
    """Sample ``index``'s camera for each of the rig's ``views``, or None for the five views (their table)."""
    if rig.type == "orthographic5":
        return None
    if rig.type == "r2n2":
        rng = np.random.default_rng([seed, index, RIG_STREAM])
        cameras = []
        for _ in views:
            azimuth, elevation = rng.uniform(*R2N2_AZIMUTH), rng.uniform(*R2N2_ELEVATION)
            distance = rng.uniform(*R2N2_RATIO) * R2N2_DISTANCE
            cameras.append(r2n2_camera(azimuth, elevation, distance, size, rig.focal))
    else:
        cameras = sphere_cameras(len(views), rig.distance, rig.focal * size, size)
    return dict(zip(views, cameras))


def sphere_cameras(n: int, distance: float, focal: float, size: int) -> list[Camera]:
    """``n`` pinhole cameras on a Fibonacci lattice of the sphere of ``distance`` around the origin."""
    cameras = []
    golden = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(n):
        z = 1.0 - 2.0 * (i + 0.5) / n
        radius = math.sqrt(max(1.0 - z * z, 0.0))
        direction = np.array([radius * math.cos(golden * i), radius * math.sin(golden * i), z])
        cameras.append(pinhole(distance * direction, focal, size))  # |z| < 1: never looking along up
    return cameras


def example_cameras(data: DataSpec, batch: int) -> Optional[torch.Tensor]:
    """Cameras ``[B, V, CAMERA_DIM]`` for a pipeline's views where no dataset gives them (timing a
    model on random images): none for the five views (their table), a rig's first sample's else;
    views of a dataset's own (R2N2's) take the r2n2 rig's."""
    if all(v in VIEWS for v in data.views):
        return None
    rig = data.rig if data.rig.type != "orthographic5" else RigSpec(type="r2n2", views=max(len(data.views), 1))
    names = rig.view_names()
    cameras = rig_cameras(rig, names, data.image_size, data.seed, 0)
    return cameras_tensor([cameras[n] for n in names[: len(data.views)]])[None].expand(batch, -1, -1)
