"""A fixture in exactly the 3D-R2N2 layout, built from recon's own shapes (for the r2n2_shapenet tests).

Two categories (cones and pyramids: shapes that are not symmetric under the swap of up and depth,
so a wrong axis order shows) of the generator's shapes, each rendered through 24 perspective
cameras drawn as 3D-R2N2 drew them (azimuth, elevation 25-30 degrees, distance ratio) as 137 px
RGBA PNGs, with voxels written by recon's binvox writer in R2N2's y-up model axes and a binvox
scale of GRID_SIDE. The cameras are written here from 3D-R2N2's Blender setup alone, not from
recon's camera code: a Blender camera (looking down its -z, up its +y) at
``distance * (cos el cos az, -cos el sin az, sin el)`` tracked to the origin, with Blender's
default lens (35 mm on a 32 mm sensor), its rays cast here through every pixel centre.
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
CATEGORIES = {"90000001": "cone", "90000002": "pyramid"}
SPLIT_OF = ["train", "train", "val", "test"]  # per category, in model order
GRID_SIDE = 0.9  # the binvox header's scale: the grid's side in the renderer's units
DISTANCE = 1.8  # camera distance per unit of distance ratio, in those units
FOCAL = 35.0 / 32.0 * SIZE  # pixels


def blender_camera(azimuth: float, elevation: float, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, R, t)`` of the rendering, in recon's unit-cube frame and OpenCV's camera axes (x right,
    y down, z forward), built the way Blender places and tracks a camera."""
    az, el = math.radians(azimuth), math.radians(elevation)
    location = DISTANCE * ratio / GRID_SIDE * np.array([math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az),
                                                        math.sin(el)])
    # Track-to: Blender's camera -z points at the origin and its +y is as near world +z as it can be.
    back = location / np.linalg.norm(location)  # Blender's camera +z
    side = np.array([-back[1], back[0], 0.0]) / math.hypot(back[0], back[1])  # +x: horizontal, right
    up = np.cross(back, side)  # +y
    blender_to_world = np.stack([side, up, back], axis=1)
    opencv = blender_to_world @ np.diag([1.0, -1.0, -1.0])  # OpenCV's axes: y down, z forward
    R = opencv.T
    c = (SIZE - 1) / 2
    return np.array([[FOCAL, 0, c], [0, FOCAL, c], [0, 0, 1.0]]), R, -R @ location


def render_rgba(shape, pose, look, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    rows, cols = np.meshgrid(np.arange(SIZE), np.arange(SIZE), indexing="ij")
    through = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones((SIZE, SIZE))], axis=-1)
    directions = through.reshape(-1, 3) @ R  # R^T applied to row vectors
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    origins = np.broadcast_to(-R.T @ t, directions.shape)
    hit, local = trace(shape, pose, origins, directions)
    rgba = np.zeros((SIZE * SIZE, 4), np.uint8)
    rgba[hit, :3] = np.clip(np.rint(shade(shape, pose, local, look, directions[hit]) * 255), 0, 255)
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
            write_binvox(root / "ShapeNetVox32" / tid / mid / "model.binvox", from_conventions(grid),
                         translate=(-GRID_SIDE / 2,) * 3, scale=GRID_SIDE)
            folder = root / "ShapeNetRendering" / tid / mid / "rendering"
            folder.mkdir(parents=True)
            look = random_appearance(rng)
            lines = []
            for i in range(RENDERINGS):
                az, el, ratio = float(rng.uniform(0, 360)), float(rng.uniform(25, 30)), float(rng.uniform(0.65, 0.9))
                lines.append(f"{az} {el} 0 {ratio} 25")
                rgba = render_rgba(shape, pose, look, *blender_camera(az, el, ratio))
                cv2.imwrite(str(folder / f"{i:02d}.png"), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
            (folder / "rendering_metadata.txt").write_text("\n".join(lines) + "\n")
            (folder / "renderings.txt").write_text("".join(f"{i:02d}.png\n" for i in range(RENDERINGS)))
        taxonomy.append(entry)
    (root / "ShapeNet.json").write_text(json.dumps(taxonomy, indent=2))
    return truth
