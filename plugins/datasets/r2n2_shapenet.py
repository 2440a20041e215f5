"""ShapeNet in the 3D-R2N2 layout, with Pix2Vox's splits: the ``r2n2_shapenet`` dataset source.

On disk, relative to the dataset root (``--data``, ``data.root``, else ``datasets/ShapeNet``)
unless given as absolute paths::

    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/00.png .. 23.png   RGBA, 137 x 137 px
    ShapeNetRendering/<taxonomy_id>/<model_id>/rendering/rendering_metadata.txt
    ShapeNetVox32/<taxonomy_id>/<model_id>/model.binvox                      32^3
    ShapeNet.json    [{taxonomy_id, taxonomy_name, train: [ids], val: [ids], test: [ids]}, ...]

Line ``i`` of ``rendering_metadata.txt`` describes ``ii.png``: azimuth, elevation, in-plane
rotation (degrees), distance ratio and field of view. The views are named by their slot,
``r2n2_00`` .. : at evaluation slot ``i`` holds rendering ``i`` (the first n, as Pix2Vox tests), in
training n renderings drawn at random (as Pix2Vox trains). Each view travels with its camera
(``cameras [V, CAMERA_DIM]``, after the crop and the resize), so a camera-aware fuser (``lift``)
reads them as any fuser of any views (``view_attention``, ``mean``, ``max``) reads the images;
``renderings [V]`` says which rendering each slot holds.

Images: alpha 0 is background, composited on one colour per sample drawn from ``background``
(Pix2Vox: 225..255 per channel in training, 240 at test), centre-cropped to ``crop`` (Pix2Vox's
128) and resized to ``data.image_size``; ``masks`` are alpha > 0. ``kinds`` (so ``per_kind`` in
evaluation) are the taxonomy names.

Voxels: ShapeNet's models are y-up, and binvox keeps a model's axes, so :func:`read_binvox` (as
binvox-rw-py's ``read_as_3d_array``, which 3D-R2N2 and Pix2Vox use) gives R2N2's grids as
``[x, y (up), z]`` of the model. recon's world is z-up (docs/conventions.md): ``X = x, Y = -z,
Z = y``, a rotation (determinant +1), never a mirror; on the grid ``ours[i, j, k] = r2n2[i, k,
D - 1 - j]`` (:func:`to_conventions`). ShapeNet's models face +x, so azimuth 0 shows a model's
front and recon's ``front`` view (at -y) sees its right side.

Cameras (measured on real files of the release with ``bench/r2n2_cameras.py``): the 32^3 grid
centred on the origin with the side the binvox header's scale gives, the camera at
``d (cos el cos az, -cos el sin az, sin el)`` in recon's frame looking at the origin, up +z, with
``d = R2N2_DISTANCE x`` the distance ratio in units of that side, and Blender's default lens
(35 mm on a 32 mm sensor: ``R2N2_FOCAL`` of the image width); the metadata's fifth field did not
set the lens.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
import torch
from pydantic import Field, field_validator
from torch.utils.data import Dataset

from recon.core import (
    DATASETS_DIR,
    R2N2_DISTANCE,
    Augmenter,
    Camera,
    DataError,
    DatasetSource,
    Params,
    PipelineError,
    cameras_tensor,
    hookimpl,
    normalize,
    r2n2_camera,
    read_binvox,
    read_json,
)

VIEW_PREFIX = "r2n2"
SPLITS = ("train", "val", "test")
METADATA = "rendering_metadata.txt"
METADATA_FIELDS = ("azimuth", "elevation", "in_plane", "distance_ratio", "fov")


def to_conventions(grid: np.ndarray) -> np.ndarray:
    """An R2N2 grid ``[x, y (up), z]`` of the model as recon's ``[x, y, z]`` with z up."""
    return np.ascontiguousarray(np.flip(grid, axis=2).transpose(0, 2, 1))


def from_conventions(grid: np.ndarray) -> np.ndarray:
    """The inverse of :func:`to_conventions`: recon's grid in R2N2's model axes (to write ``.binvox``)."""
    return np.ascontiguousarray(np.flip(grid.transpose(0, 2, 1), axis=2))


class Background(Params):
    """Per-channel ranges ``[low, high]`` of the one background colour drawn per sample; low == high fixes it."""

    train: tuple[int, int] = (225, 255)
    eval: tuple[int, int] = (240, 240)

    @field_validator("train", "eval")
    @classmethod
    def _range(cls, v: tuple[int, int]) -> tuple[int, int]:
        if not 0 <= v[0] <= v[1] <= 255:
            raise ValueError(f"a colour range needs 0 <= low <= high <= 255 (got {list(v)})")
        return v


class R2N2Params(Params):
    rendering_root: Path = Field(Path("ShapeNetRendering"), description="relative to the dataset root, or absolute")
    voxel_root: Path = Field(Path("ShapeNetVox32"), description="relative to the dataset root, or absolute")
    taxonomy_file: Path = Field(Path("ShapeNet.json"), description="Pix2Vox's split file; relative to the dataset root")
    views: int = Field(5, ge=1, le=24, description="views per sample: the first n at evaluation, n random in training")
    background: Background = Field(default_factory=Background)
    crop: Optional[int] = Field(
        128, ge=1, description="centre crop (px) before the resize, as Pix2Vox; none: whole image"
    )
    skip_missing: bool = Field(
        False, description="skip models missing on disk (with a warning and a count) instead of failing"
    )


@dataclass(frozen=True)
class Model:
    """One model of a split, checked on disk: where its files are and its renderings' metadata ``[24, 5]``."""

    taxonomy_id: str
    taxonomy_name: str
    model_id: str
    rendering_dir: Path
    binvox: Path
    metadata: np.ndarray

    @property
    def id(self) -> str:
        return f"{self.taxonomy_id}/{self.model_id}"


def read_taxonomy(path: Path) -> list[dict]:
    """Pix2Vox's ``ShapeNet.json``: a list of ``{taxonomy_id, taxonomy_name, train, val, test}``."""
    entries = read_json(path, list, "a list of {taxonomy_id, taxonomy_name, train: [ids], val: [ids], test: [ids]}",
                        missing=f"{path} is missing; expected Pix2Vox's ShapeNet.json", label="taxonomy file ")
    for i, entry in enumerate(entries):
        missing = [
            k for k in ("taxonomy_id", "taxonomy_name", *SPLITS) if not isinstance(entry, dict) or k not in entry
        ]
        if missing:
            raise DataError(f"taxonomy file {path}: entry {i} has no {', '.join(missing)}")
    return entries


def read_metadata(path: Path) -> np.ndarray:
    """``rendering_metadata.txt`` as float32 ``[N, 5]``, one line per rendering."""
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError as e:
        raise DataError(f"{path} is missing; expected one line per rendering: {' '.join(METADATA_FIELDS)}") from e
    rows = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != len(METADATA_FIELDS) or not np.isfinite(values).all():
            raise DataError(
                f"{path}:{number}: {line!r} is not a metadata line; expected {len(METADATA_FIELDS)} numbers: "
                + " ".join(METADATA_FIELDS)
            )
        rows.append(values)
    return np.asarray(rows, dtype=np.float32).reshape(-1, len(METADATA_FIELDS))


def rendering_file(index: int) -> str:
    return f"{index:02d}.png"


def _check_model(entry: dict, model_id: str, renderings: Path, voxels: Path, views: int) -> Model:
    """The model's files, or a :class:`DataError` naming the first one missing or broken."""
    tid = str(entry["taxonomy_id"])
    folder = renderings / tid / model_id / "rendering"
    binvox = voxels / tid / model_id / "model.binvox"
    for path, what in ((folder, "its renderings folder"), (binvox, "its voxels")):
        if not path.exists():
            raise DataError(f"model {tid}/{model_id} ({entry['taxonomy_name']}): {path} is missing ({what})")
    metadata = read_metadata(folder / METADATA)
    if len(metadata) < views:
        raise DataError(
            f"model {tid}/{model_id}: {folder / METADATA} describes {len(metadata)} renderings; "
            f"the source needs {views} views"
        )
    for i in range(len(metadata)):
        if not (folder / rendering_file(i)).is_file():
            raise DataError(
                f"model {tid}/{model_id} ({entry['taxonomy_name']}): view {folder / rendering_file(i)} "
                f"is missing ({METADATA} describes {len(metadata)} renderings)"
            )
    return Model(tid, str(entry["taxonomy_name"]), model_id, folder, binvox, metadata)


def index_split(
    taxonomy: list[dict], split: str, renderings: Path, voxels: Path, views: int, skip_missing: bool
) -> list[Model]:
    """The models of ``split`` found whole on disk; with ``skip_missing`` the others are counted and warned of."""
    models, skipped = [], []
    for entry in taxonomy:
        for model_id in entry[split]:
            try:
                models.append(_check_model(entry, str(model_id), renderings, voxels, views))
            except DataError as e:
                if not skip_missing:
                    raise DataError(
                        f"{e} (listed in the {split} split; set data.source.params.skip_missing: true "
                        "to skip such models)"
                    ) from e
                skipped.append(str(e))
    if skipped:
        warnings.warn(
            f"r2n2_shapenet: skipped {len(skipped)} of {len(models) + len(skipped)} {split} models "
            f"missing or broken on disk; first: {skipped[0]}",
            stacklevel=2,
        )
    return models


def _read_rgba(path: Path) -> np.ndarray:
    array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise DataError(f"{path} is not a readable image; expected an RGBA PNG")
    if array.ndim != 3 or array.shape[2] != 4:
        raise DataError(
            f"{path} has no alpha channel (shape {array.shape}); expected an RGBA PNG (alpha 0 = background)"
        )
    return cv2.cvtColor(array, cv2.COLOR_BGRA2RGBA)


def _crop_window(h: int, w: int, size: Optional[int]) -> tuple[int, int, int, int]:
    """``(top, left, height, width)`` of the centre crop of an ``h x w`` image."""
    if size is None or (h <= size and w <= size):
        return 0, 0, h, w
    top, left = max((h - size) // 2, 0), max((w - size) // 2, 0)
    return top, left, min(size, h), min(size, w)


def _resize(array: np.ndarray, size: int, nearest: bool) -> np.ndarray:
    if array.shape[:2] == (size, size):
        return array
    # Area averaging when shrinking, as the other loaders do; bilinear when enlarging, as Pix2Vox does.
    method = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA if array.shape[0] > size else cv2.INTER_LINEAR
    return cv2.resize(array, (size, size), interpolation=method)


class R2N2Dataset(Dataset):
    """One split of ShapeNet in the R2N2 layout, as items of the batch contract."""

    def __init__(
        self,
        models: list[Model],
        views: int,
        *,
        train: bool,
        params: R2N2Params,
        image_size: int,
        resolution: int,
        augmenter: Optional[Augmenter],
        view_counts: Optional[tuple[int, int]] = None,
    ):
        self.models = models
        # Each training batch takes k views, k drawn per batch by the loader, which then asks for (index, k).
        self.view_counts = view_counts
        self.n_views = views
        self.train = train
        self.params = params
        self.image_size = image_size
        self.resolution = resolution
        self.augmenter = augmenter
        self.views = R2N2Source.view_names(params)

    def __len__(self) -> int:
        return len(self.models)

    def _renderings(self, model: Model) -> list[int]:
        if self.train:
            return torch.randperm(len(model.metadata))[: self.n_views].tolist()
        return list(range(self.n_views))

    def _voxels(self, model: Model) -> tuple[np.ndarray, float]:
        """The model's grid in recon's axes, and its side in the renderer's units (the binvox scale)."""
        box = read_binvox(model.binvox)
        if box.voxels.shape[0] != self.resolution:
            raise DataError(
                f"{model.binvox} is {box.voxels.shape[0]}^3; the pipeline's data.resolution is {self.resolution} "
                "(ShapeNetVox32 is 32^3)"
            )
        return to_conventions(box.voxels), box.scale

    def _camera(self, model: Model, rendering: int, scale: float, shape: tuple[int, int]) -> Camera:
        """The camera of one rendering, as its image reaches the model: cropped, then resized."""
        azimuth, elevation, in_plane, ratio = (float(x) for x in model.metadata[rendering, :4])
        camera = r2n2_camera(azimuth, elevation, ratio * R2N2_DISTANCE / scale, shape[1], in_plane=in_plane)
        camera = Camera(camera.model, camera.K, camera.R, camera.t, shape[1], shape[0])
        top, left, h, w = _crop_window(*shape, self.params.crop)
        return camera.cropped(left, top, w, h).resized(self.image_size, self.image_size)

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        index, count = key if isinstance(key, tuple) else (key, self.n_views)
        model = self.models[index]
        chosen = self._renderings(model)[:count]
        low, high = self.params.background.train if self.train else self.params.background.eval
        colour = torch.randint(low, high + 1, (3,)).numpy().astype(np.uint8)
        grid, scale = self._voxels(model)
        images, masks, cameras = [], [], []
        for i in chosen:
            rgba = _read_rgba(model.rendering_dir / rendering_file(i))
            cameras.append(self._camera(model, i, scale, rgba.shape[:2]))
            top, left, h, w = _crop_window(*rgba.shape[:2], self.params.crop)
            rgba = rgba[top : top + h, left : left + w]
            foreground = rgba[..., 3] > 0
            rgb = np.where(foreground[..., None], rgba[..., :3], colour)
            images.append(_resize(rgb, self.image_size, nearest=False))
            masks.append(_resize(foreground.astype(np.uint8), self.image_size, nearest=True) > 0)
        images_t = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).contiguous()
        masks_t = torch.from_numpy(np.stack(masks))
        if self.augmenter is not None:
            images_t, masks_t = self.augmenter(images_t, masks_t)
        return {
            "id": model.id,
            "images": normalize(images_t),
            "masks": masks_t,
            "voxels": torch.from_numpy(grid.astype(np.float32)),
            "points": torch.zeros((0, 3)),
            "kind": model.taxonomy_name,
            "views": self.views[:count],
            "meta": {
                "taxonomy_id": model.taxonomy_id,
                "taxonomy_name": model.taxonomy_name,
                "model_id": model.model_id,
                "renderings": chosen,
            },
            "cameras": cameras_tensor(cameras),
            "renderings": torch.tensor(chosen, dtype=torch.long),
        }


class R2N2Source(DatasetSource):
    name = "r2n2_shapenet"
    summary = "ShapeNet in the 3D-R2N2 layout (renderings, ShapeNetVox32) with Pix2Vox's ShapeNet.json splits"
    Params = R2N2Params

    def __init__(self, params: R2N2Params, data):
        super().__init__(params, data)
        names = self.view_names(params)
        if tuple(data.views) != names:
            raise PipelineError(
                f"data.views is {', '.join(data.views)}, but data.source 'r2n2_shapenet' with views: {params.views} "
                f"gives {', '.join(names)}; set data.views: [{', '.join(names)}]"
            )

    @classmethod
    def view_names(cls, params: R2N2Params) -> tuple[str, ...]:
        return tuple(f"{VIEW_PREFIX}_{i:02d}" for i in range(params.views))

    def default_root(self) -> Path:
        return Path(self.data.root) if self.data.root is not None else DATASETS_DIR / "ShapeNet"

    def paths(self, root: Path) -> tuple[Path, Path, Path]:
        """The renderings folder, the voxels folder and the taxonomy file (``/`` keeps absolute ones)."""
        p = self.params
        return root / p.rendering_root, root / p.voxel_root, root / p.taxonomy_file

    def prepare(self, root: Path, progress: bool = True) -> Path:
        missing = [str(path) for path in self.paths(root) if not path.exists()]
        if missing:
            raise DataError(
                f"ShapeNet in the 3D-R2N2 layout is not at {root}: {', '.join(missing)} missing. recon never downloads "
                "it: put 3D-R2N2's ShapeNetRendering.tgz and ShapeNetVox32.tgz, unpacked, and Pix2Vox's ShapeNet.json "
                "there (see the README), or point --data / data.source.params at them"
            )
        read_taxonomy(self.paths(root)[2])
        return root

    def open(self, root: Path, split: str, augment: bool = False, load_points: bool = False) -> R2N2Dataset:
        if split not in SPLITS:
            raise DataError(f"r2n2_shapenet has the splits {', '.join(SPLITS)} (got {split!r})")
        renderings, voxels, taxonomy_file = self.paths(root)
        models = index_split(
            read_taxonomy(taxonomy_file), split, renderings, voxels, self.params.views, self.params.skip_missing
        )
        spec = self.data.augment
        if augment and spec.symmetries.p > 0:
            raise DataError(
                "data.augment.symmetries turns samples seen by the geometry table's orthographic views; "
                "r2n2_shapenet's views are perspective cameras with no such turns: set it to 0"
            )
        return R2N2Dataset(
            models,
            self.params.views,
            train=split == "train",
            params=self.params,
            image_size=self.data.image_size,
            resolution=self.data.resolution,
            augmenter=Augmenter(spec) if augment and spec.enabled else None,
            view_counts=self.data.train_views if augment else None,
        )


def loading_rate(dataset: Dataset, samples: int = 64) -> float:
    """Samples per second of reading ``dataset`` item by item in this process (the loader's cost per worker)."""
    count = min(samples, len(dataset))
    dataset[0]  # the first read pays for imports and caches, not for the data
    start = time.perf_counter()
    for i in range(count):
        dataset[i]
    return count / (time.perf_counter() - start)


@hookimpl
def recon_stages():
    return [R2N2Source]
