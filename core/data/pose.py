"""Random rotation, scale and placement of a shape in the unit cube.

A local point ``q`` goes to the world point ``p = scale * R q + translation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Room left between the object and the cube's faces, so that voxelisation and the views never
# clip the object.
MARGIN = 0.03
# The object's largest world extent, as a fraction of the cube's side.
SIZE_RANGE = (0.7, 0.94)


@dataclass(frozen=True)
class Pose:
    quaternion: np.ndarray  # w, x, y, z; unit norm
    scale: float
    translation: np.ndarray  # [3]

    @property
    def rotation(self) -> np.ndarray:
        return quaternion_to_matrix(self.quaternion)

    def to_world(self, q: np.ndarray) -> np.ndarray:
        return self.scale * q @ self.rotation.T + self.translation

    def to_local(self, p: np.ndarray) -> np.ndarray:
        # (p - t) R / s is R^T (p - t) / s for row vectors.
        return (p - self.translation) @ self.rotation / self.scale

    def direction_to_local(self, d: np.ndarray) -> np.ndarray:
        return d @ self.rotation


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def random_quaternion(rng: np.random.Generator, mode: str) -> np.ndarray:
    """``none``: identity; ``yaw``: uniform about z; ``any``: uniform over all rotations."""
    if mode == "none":
        return np.array([1.0, 0.0, 0.0, 0.0])
    if mode == "yaw":
        half = rng.uniform(-np.pi, np.pi) / 2
        return np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
    if mode == "any":
        # A normalised 4D Gaussian is uniform on the rotation group; w >= 0 picks one of q, -q.
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        return q if q[0] >= 0 else -q
    raise ValueError(f"unknown pose mode {mode!r}; expected none, yaw or any")


def random_pose(rng: np.random.Generator, mode: str, surface: np.ndarray) -> Pose:
    """Rotate, then scale and place the object so that ``surface`` (dense local surface points)
    lies inside the cube with :data:`MARGIN` to spare."""
    quaternion = random_quaternion(rng, mode)
    rotated = surface @ quaternion_to_matrix(quaternion).T
    low, high = rotated.min(axis=0), rotated.max(axis=0)
    extent = high - low
    scale = rng.uniform(*SIZE_RANGE) / extent.max()
    room = np.maximum(1.0 - 2 * MARGIN - scale * extent, 0.0)
    # Place the scaled box's low corner anywhere in the room that is left along each axis.
    corner = -0.5 + MARGIN + rng.uniform(0.0, 1.0, size=3) * room
    translation = corner - scale * low
    return Pose(quaternion, float(scale), translation)


def rest_on_layer(pose: Pose, surface: np.ndarray, resolution: int) -> Pose:
    """Shift the pose vertically so the object's lowest point lies just below a layer of voxel
    centres.

    Without rotation (or with yaw only) a flat base is parallel to the voxel layers. Wherever
    it falls between two layers, a sloped side meeting it (a pyramid's, a prism's) keeps no voxel
    centre within a band along the edge, and the grid's top silhouette shrinks by up to a
    voxel all round; resting the base on a layer makes the grid agree with the rendered mask.
    """
    lowest = pose.to_world(surface)[:, 2].min()
    layer = np.round((lowest + 0.5) * resolution - 0.5)  # index of the nearest centre layer
    target = (layer + 0.25) / resolution - 0.5
    translation = pose.translation + np.array([0.0, 0.0, target - lowest])
    return Pose(pose.quaternion, pose.scale, translation)
