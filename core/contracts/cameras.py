"""Cameras as data: pinhole and orthographic, in the unit-cube frame of a sample's voxel grid.

A camera maps world points to pixels of its stored image (OpenCV's frame: x right, y down, z
forward, away from the camera): ``x_c = R x + t``, then pinhole ``u = fx x_c / z_c + cx``,
``v = fy y_c / z_c + cy``, or orthographic ``u = fx x_c + cx``, ``v = fy y_c + cy``. Pixel
``(0, 0)`` is the centre of the top-left pixel. As JSON::

    {"model": "pinhole" | "orthographic", "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
     "R": 3x3, "t": [3], "width": W, "height": H}

The five views of the conventions are five orthographic cameras (:func:`view_camera`). In a
batch, a sample's cameras travel as ``[V, CAMERA_DIM]`` float vectors (:meth:`Camera.vector`),
which collate, move to a device and select by view like any tensor; :func:`project` projects
world points through a batch of them in torch.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from .errors import DataError
from .geometry import VIEWS, Symmetry

CAMERA_MODELS = ("pinhole", "orthographic")
CAMERA_KEYS = ("model", "K", "R", "t", "width", "height")
# fx, fy, cx, cy, R (row major, 9), t (3), width, height, orthographic (1 or 0)
CAMERA_DIM = 19
ORTHONORMAL_TOLERANCE = 1e-4


def _unit_cube_points(n: int = 5) -> np.ndarray:
    c = np.linspace(-0.5, 0.5, n)
    return np.stack(np.meshgrid(c, c, c, indexing="ij"), axis=-1).reshape(-1, 3)


CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


@dataclass(frozen=True, eq=False)
class Camera:
    """One view's camera; ``K``, ``R`` float64 ``[3, 3]``, ``t`` ``[3]``, the image ``width x height``."""

    model: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @property
    def orthographic(self) -> bool:
        return self.model == "orthographic"

    @property
    def centre(self) -> np.ndarray:
        """Where a pinhole camera is in the world (for an orthographic one: a point on its axis)."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        """The world direction the camera looks along (its +z)."""
        return self.R[2]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points ``[..., 3]`` to pixels ``[..., 2]`` (column, row) and depths ``z_c`` ``[...]``."""
        cam = np.asarray(points, dtype=np.float64) @ self.R.T + self.t
        z = cam[..., 2]
        xy = cam[..., :2] if self.orthographic else cam[..., :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)[..., None]
        return xy * np.diag(self.K)[:2] + self.K[:2, 2], z

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """The world ray of every pixel centre, row major: origins and unit directions ``[H * W, 3]``.

        A pinhole camera's rays start at its centre; an orthographic camera's on the plane
        ``z_c = 0`` through its centre, all along :attr:`forward`.
        """
        rows, cols = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        x = (cols.ravel() - self.K[0, 2]) / self.K[0, 0]
        y = (rows.ravel() - self.K[1, 2]) / self.K[1, 1]
        if self.orthographic:
            origins = (np.stack([x, y, np.zeros_like(x)], axis=-1) - self.t) @ self.R
            return origins, np.broadcast_to(self.forward, origins.shape).copy()
        directions = np.stack([x, y, np.ones_like(x)], axis=-1) @ self.R
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        return np.broadcast_to(self.centre, directions.shape).copy(), directions

    def depth_range(self) -> tuple[float, float]:
        """The nearest and farthest ``z_c`` of the unit cube: depths are read as fractions of it."""
        _, z = self.project(CUBE_CORNERS)
        return float(z.min()), float(z.max())

    def resized(self, width: int, height: int) -> "Camera":
        """The camera of its image resized to ``width x height`` (pixel centres stay pixel centres)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0], K[1, 1] = K[0, 0] * sx, K[1, 1] * sy
        K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
        return Camera(self.model, K, self.R, self.t, int(width), int(height))

    def cropped(self, left: int, top: int, width: int, height: int) -> "Camera":
        """The camera of the ``width x height`` window of its image whose top-left pixel is ``(left, top)``."""
        K = self.K.copy()
        K[0, 2], K[1, 2] = K[0, 2] - left, K[1, 2] - top
        return Camera(self.model, K, self.R, self.t, int(width), int(height))

    def vector(self) -> np.ndarray:
        """The camera as ``[CAMERA_DIM]`` float32, the form it travels in a batch."""
        K = self.K
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], self.R.ravel(), self.t,
                               [self.width, self.height, float(self.orthographic)]]).astype(np.float32)

    @classmethod
    def from_vector(cls, v: Sequence[float]) -> "Camera":
        v = np.asarray(v, dtype=np.float64)
        K = np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1]])
        return cls("orthographic" if v[18] > 0.5 else "pinhole", K, v[4:13].reshape(3, 3), v[13:16].copy(),
                   int(round(v[16])), int(round(v[17])))

    def to_json(self) -> dict[str, Any]:
        return {"model": self.model, "K": _rounded(self.K), "R": _rounded(self.R), "t": _rounded(self.t),
                "width": self.width, "height": self.height}

    @classmethod
    def from_json(cls, obj: Any, where: str = "camera") -> "Camera":
        """A camera from its JSON form, refused with a message naming ``where`` when it is not one."""
        if not isinstance(obj, Mapping):
            raise DataError(f"{where}: a camera is a mapping with {', '.join(CAMERA_KEYS)} (got {type(obj).__name__})")
        missing = [k for k in CAMERA_KEYS if k not in obj]
        unknown = sorted(set(obj) - set(CAMERA_KEYS))
        problems = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unknown key(s) {', '.join(unknown)}"] if unknown else [])
        if problems:
            raise DataError(f"{where}: " + "; ".join(problems))
        if obj["model"] not in CAMERA_MODELS:
            raise DataError(f"{where}: model must be {' or '.join(CAMERA_MODELS)} (got {obj['model']!r})")
        K, R, t = (_matrix(obj[k], shape, f"{where}: {k}") for k, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))))
        size = []
        for key in ("width", "height"):
            value = obj[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise DataError(f"{where}: {key} must be a whole number of pixels, 1 or more (got {value!r})")
            size.append(value)
        camera = cls(obj["model"], K, R, t, *size)
        camera.check(where)
        return camera

    def check(self, where: str = "camera") -> "Camera":
        """Refuse a camera that cannot be one: R not a rotation, K not of the pinhole form, or
        the unit cube entirely outside its image."""
        K, R = self.K, self.R
        if not all(np.isfinite(a).all() for a in (K, R, self.t)):
            raise DataError(f"{where}: K, R and t must be finite numbers")
        if np.abs(R @ R.T - np.eye(3)).max() > ORTHONORMAL_TOLERANCE or np.linalg.det(R) < 0:
            raise DataError(f"{where}: R must be a rotation (orthonormal, determinant +1), got {_rounded(R)}")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or K[1, 0] != 0 or list(K[2]) != [0, 0, 1]:
            raise DataError(f"{where}: K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                            f"got {_rounded(K)}")
        if not self.sees_cube():
            raise DataError(f"{where}: the unit cube [-0.5, 0.5]^3 is entirely outside the camera's "
                            f"{self.width}x{self.height} image (or behind it)")
        return self

    def sees_cube(self) -> bool:
        uv, z = self.project(_unit_cube_points())
        u, v = uv[:, 0], uv[:, 1]
        inside = (u >= -0.5) & (u <= self.width - 0.5) & (v >= -0.5) & (v <= self.height - 0.5)
        return bool((inside & ((z > 1e-6) | self.orthographic)).any())


def _matrix(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{where} must be numbers of shape {list(shape)}") from e
    if a.shape != shape:
        raise DataError(f"{where} must have shape {list(shape)}, got {list(a.shape)}")
    return a


def _rounded(a: np.ndarray) -> list:
    return np.round(np.asarray(a, dtype=np.float64), 9).tolist()


def look_at(centre: Sequence[float], target: Sequence[float] = (0.0, 0.0, 0.0),
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """``R, t`` of a camera at ``centre`` looking at ``target``, the image's up along ``up``:
    its columns run along ``forward x up``, its rows down, as in the conventions' views."""
    centre, forward = np.asarray(centre, float), np.asarray(target, float) - np.asarray(centre, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        raise DataError(f"a camera looking along {forward.round(6).tolist()} has no image up along {list(up)}")
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(forward, right), forward])
    return R, -R @ centre


def pinhole(centre: Sequence[float], focal: float, size: int, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> Camera:
    """A square pinhole camera at ``centre`` looking at ``target``, focal length ``focal`` pixels,
    the principal point at the image's centre."""
    R, t = look_at(centre, target, up)
    c = (size - 1) / 2
    return Camera("pinhole", np.array([[focal, 0, c], [0, focal, c], [0, 0, 1.0]]), R, t, size, size)


@functools.cache
def _view_camera(view: str, size: int) -> Camera:
    v = VIEWS[view]
    axes = np.eye(3)
    R = np.stack([v.col_sign * axes[v.col_axis], v.row_sign * axes[v.row_axis], v.depth_sign * axes[v.depth_axis]])
    # Orthographic, the image exactly over the cube's extent; depth 0 on the camera's face of it.
    c = size / 2 - 0.5
    return Camera("orthographic", np.array([[size, 0, c], [0, size, c], [0, 0, 1.0]]), R, np.array([0, 0, 0.5]),
                  size, size)


def view_camera(view: str, size: int) -> Camera:
    """The camera of one of the conventions' five views, for an image of ``size x size`` pixels."""
    return _view_camera(view, int(size))


def cameras_tensor(cameras: Sequence[Camera]) -> torch.Tensor:
    """``[V, CAMERA_DIM]`` float32: the form a sample's cameras travel in."""
    return torch.from_numpy(np.stack([c.vector() for c in cameras]))


def turned_cameras(cameras: torch.Tensor, turn: Symmetry) -> torch.Tensor:
    """Cameras ``[..., CAMERA_DIM]`` that see the object turned by ``turn`` as ``cameras`` saw the
    object itself: each pixel the same surface point, so the views need no rendering. A rotation
    turns each camera with the world (``R Q^T``), and the images stay as they were; a mirror has
    no such camera, so the cameras returned are those of the images flipped left to right
    (``turn.mirrors``: flip them), each camera's x axis and principal point mirrored with them."""
    q = torch.as_tensor(turn.matrix, dtype=cameras.dtype, device=cameras.device)
    out = cameras.clone()
    rotation = cameras[..., 4:13].unflatten(-1, (3, 3)) @ q.T
    if turn.mirrors:
        rotation[..., 0, :] = -rotation[..., 0, :]
        out[..., 13] = -cameras[..., 13]  # t's x, mirrored with the camera's x axis
        out[..., 2] = cameras[..., 16] - 1 - cameras[..., 2]  # cx in the flipped image
    out[..., 4:13] = rotation.flatten(-2)
    return out


def project(cameras: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World points ``[N, 3]`` through cameras ``[..., CAMERA_DIM]``: pixels ``[..., N, 2]`` and
    depths ``z_c`` ``[..., N]``, in the cameras' dtype and device."""
    cameras = cameras.to(points.dtype) if not cameras.dtype.is_floating_point else cameras
    points = points.to(cameras.dtype)
    R = cameras[..., 4:13].unflatten(-1, (3, 3))
    cam = torch.einsum("...ij,nj->...ni", R, points) + cameras[..., None, 13:16]
    z = cam[..., 2]
    ortho = cameras[..., 18, None, None] > 0.5
    safe = torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)
    xy = torch.where(ortho, cam[..., :2], cam[..., :2] / safe[..., None])
    return xy * cameras[..., None, 0:2] + cameras[..., None, 2:4], z


def to_grid(uv: torch.Tensor, cameras: torch.Tensor) -> torch.Tensor:
    """Pixels ``[..., N, 2]`` of the cameras' images as ``grid_sample`` coordinates in ``[-1, 1]``
    (``align_corners=False``), so a map of any size covering the image is sampled in the right place."""
    size = cameras[..., None, 16:18]
    return (uv + 0.5) / size * 2.0 - 1.0


def depth_ranges(cameras: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per camera the nearest and farthest ``z_c`` of the unit cube ``[...]``: depths are read as fractions of it."""
    _, z = project(cameras, torch.as_tensor(CUBE_CORNERS, dtype=cameras.dtype, device=cameras.device))
    return z.amin(-1), z.amax(-1)


# 3D-R2N2's renderings, measured on real files of the release (bench/r2n2_cameras.py): Blender's
# default lens, 35 mm on a 32 mm sensor (the metadata's fifth field, 25, did not set it), and the
# camera at R2N2_DISTANCE times the metadata's distance ratio, in units of the grid's side when the
# 32^3 grid is centred on the origin with the side the binvox header's scale gives.
R2N2_FOCAL = 35.0 / 32.0  # focal length / image width
R2N2_DISTANCE = 1.8


def r2n2_camera(azimuth: float, elevation: float, distance: float, size: int, focal: float = R2N2_FOCAL,
                in_plane: float = 0.0) -> Camera:
    """A 3D-R2N2 rendering's camera in recon's frame: at ``distance * (cos el cos az, -cos el sin az,
    sin el)`` (3D-R2N2's Blender ``setViewpoint``, its y-up model turned z-up), looking at the
    origin, up +z, turned by ``in_plane`` degrees about its axis; ``focal`` times ``size`` pixels."""
    az, el = math.radians(azimuth), math.radians(elevation)
    centre = distance * np.array([math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), math.sin(el)])
    camera = pinhole(centre, focal * size, size)
    if in_plane:
        c, s = math.cos(math.radians(in_plane)), math.sin(math.radians(in_plane))
        roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        camera = Camera(camera.model, camera.K, roll @ camera.R, roll @ camera.t, size, size)
    return camera


def r2n2_metadata_camera(line: str, scale: float, size: int, where: str = "rendering_metadata.txt",
                         distance: float = R2N2_DISTANCE, focal: float = R2N2_FOCAL) -> Camera:
    """The camera of one line of R2N2's ``rendering_metadata.txt`` (azimuth, elevation, in-plane
    rotation, distance ratio, field of view) for a model whose binvox ``scale`` is its grid's side."""
    try:
        azimuth, elevation, in_plane, ratio = (float(x) for x in line.split()[:4])
    except ValueError as e:
        raise DataError(f"{where}: a line must start with azimuth, elevation, in-plane rotation and distance "
                        f"ratio (got {line.strip()!r})") from e
    if not (scale > 0 and ratio > 0):
        raise DataError(f"{where}: distance ratio and binvox scale must be positive (got {ratio}, {scale})")
    return r2n2_camera(azimuth, elevation, ratio * distance / scale, size, focal, in_plane)
