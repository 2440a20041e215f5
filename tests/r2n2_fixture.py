"""A fixture in exactly the 3D-R2N2 layout, built from recon's own shapes (for the r2n2_shapenet tests).

The fixture: two categories (cones and pyramids: shapes that are not symmetric under the swap of
up and depth, so a wrong axis order shows) of our generator's shapes, each rendered at 24 R2N2-style
cameras (azimuth, elevation 25-30 degrees, distance ratio, 25 degree field of view) as 137 px RGBA
PNGs, with voxels written by our binvox writer in R2N2's y-up model axes. The camera is an
*orthographic approximation*: each image looks along the direction of the camera's position (in
the frame the source documents) and spans sqrt(3) world units, so the whole cube is in view.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from recon.core import write_binvox
from recon.core.data.pose import Pose
from recon.core.data.render import random_appearance, shade, trace
from recon.core.data.shapes import random_shape
from recon.core.data.voxelize import voxelize_exact
from recon.plugins.datasets.r2n2_shapenet import from_conventions

SIZE = 137
RENDERINGS = 24
SPAN = math.sqrt(3.0)
CATEGORIES = {"90000001": "cone", "90000002": "pyramid"}
SPLIT_OF = ["train", "train", "val", "test"]  # per category, in model order


def camera_frame(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors: towards the camera, the image's columns (right) and its up, in recon's frame."""
    az, el = math.radians(azimuth), math.radians(elevation)
    towards = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
    right = np.cross(-towards, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return towards, right, np.cross(right, -towards)


def render_rgba(shape, pose, look, azimuth: float, elevation: float) -> np.ndarray:
    towards, right, up = camera_frame(azimuth, elevation)
    offsets = ((np.arange(SIZE) + 0.5) / SIZE - 0.5) * SPAN
    rows, cols = np.meshgrid(offsets, offsets, indexing="ij")  # row 0 at the top: +up
    origins = towards * 1.5 + cols[..., None] * right - rows[..., None] * up
    hit, local = trace(shape, pose, origins.reshape(-1, 3), -towards)
    rgba = np.zeros((SIZE * SIZE, 4), np.uint8)
    rgba[hit, :3] = np.clip(np.rint(shade(shape, pose, local, look) * 255), 0, 255)
    rgba[hit, 3] = 255
    return rgba.reshape(SIZE, SIZE, 4)


def build_fixture(root: Path, per_category: int = 4, seed: int = 0) -> dict[str, np.ndarray]:
    """The fixture under ``root``; returns each model's grid in recon's axes, by ``taxonomy/model``."""
    taxonomy, truth = [], {}
    for c, (tid, kind) in enumerate(CATEGORIES.items()):
        entry = {"taxonomy_id": tid, "taxonomy_name": kind, "train": [], "val": [], "test": []}
        for m in range(per_category):
            rng = np.random.default_rng([seed, c, m])
            mid = f"{kind}{m:03d}"
            entry[SPLIT_OF[m % len(SPLIT_OF)]].append(mid)
            shape = random_shape(kind, rng)
            # Upright and off-centre, so a flipped or swapped axis cannot go unseen.
            pose = Pose(np.array([1.0, 0.0, 0.0, 0.0]), 0.7, rng.uniform(-0.08, 0.08, 3))
            grid = voxelize_exact(shape, pose, 32)
            truth[f"{tid}/{mid}"] = grid
            (root / "ShapeNetVox32" / tid / mid).mkdir(parents=True)
            write_binvox(root / "ShapeNetVox32" / tid / mid / "model.binvox", from_conventions(grid))
            folder = root / "ShapeNetRendering" / tid / mid / "rendering"
            folder.mkdir(parents=True)
            look = random_appearance(rng)
            lines = []
            for i in range(RENDERINGS):
                az, el = float(rng.uniform(0, 360)), float(rng.uniform(25, 30))
                lines.append(f"{az} {el} 0 {rng.uniform(0.65, 0.9)} 25")
                cv2.imwrite(
                    str(folder / f"{i:02d}.png"),
                    cv2.cvtColor(render_rgba(shape, pose, look, az, el), cv2.COLOR_RGBA2BGRA),
                )
            (folder / "rendering_metadata.txt").write_text("\n".join(lines) + "\n")
            (folder / "renderings.txt").write_text("".join(f"{i:02d}.png\n" for i in range(RENDERINGS)))
        taxonomy.append(entry)
    (root / "ShapeNet.json").write_text(json.dumps(taxonomy, indent=2))
    return truth
