"""A torch Dataset over any folder in the layout of docs/conventions.md, and its collate function.

Only what docs/conventions.md promises is relied on: manifest.json's ``split`` (and ``views`` when
present) and the files of each sample; voxels may be bool or uint8; meta.json is optional.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..config.data import AugmentSpec
from ..contracts.cameras import Camera, cameras_tensor, view_camera
from ..contracts.errors import DataError
from ..contracts.geometry import VIEW_NAMES, VIEWS, ViewError, check_views, view_symmetries
from ..contracts.images import normalize
from . import layout
from .augment import Augmenter

Draw = Literal["named", "random", "first"]


class MultiViewDataset(Dataset):
    """Samples of one split of a dataset folder.

    ``split``: train, val, test (from manifest.json) or all (every sample folder).
    ``views``: names in the order wanted (default: the manifest's views, else all five).
    ``augment``: applied to every item (pass it for training only). ``image_size``: resize
    views (and masks) to this square size when they differ.
    ``draw``: named: each view read by its name; random (training) or first (evaluation): the
    dataset holds more views than ``views`` (a rig's): ``views`` are slots, filled with as many
    of the dataset's views drawn at random, or with its first ones. ``view_counts`` (low, high):
    each training batch takes k of the slots, k uniform in [low, high] (:func:`..run.loader.make_loader`
    draws k per batch and asks for items ``(index, k)``).

    Every item carries its views' cameras ``[V, CAMERA_DIM]``, as the sample's meta.json gives
    them, else (the five views) the conventions' table, for the images as resized.
    """

    def __init__(self, root: str | Path, split: str = "train", views: Sequence[str] | None = None,
                 augment: AugmentSpec | None = None, image_size: int | None = None, load_points: bool = True,
                 draw: Draw = "named", view_counts: tuple[int, int] | None = None):
        self.root = Path(root)
        manifest = layout.read_manifest(self.root)
        self.ids = self._split_ids(manifest, split)
        stored = manifest.get("views") or list(VIEW_NAMES)
        try:
            self.views = check_views(views or stored)
        except ViewError as e:
            raise DataError(f"{self.root}: {e}") from e
        self.draw, self.stored = draw, tuple(stored)
        if draw != "named" and len(self.views) > len(self.stored):
            raise DataError(f"{self.root} holds {len(self.stored)} views per sample, fewer than the {len(self.views)} "
                            f"slots {', '.join(self.views)}")
        self.view_counts = view_counts
        self.augment = Augmenter(augment) if augment is not None and augment.enabled else None
        if self.augment is not None and augment.symmetries.p > 0:
            try:
                view_symmetries(self.views)
            except ViewError as e:
                raise DataError(f"data.augment.symmetries: {e}") from e
        self.image_size = image_size
        self.load_points = load_points

    def _split_ids(self, manifest: dict, split: str) -> list[str]:
        if split == "all":
            return layout.sample_ids(self.root)
        splits = manifest.get("split")
        where = self.root / layout.MANIFEST
        if not isinstance(splits, dict):
            raise DataError(f"{where} has no 'split' object; expected split: {{train: [ids], val: [ids], test: [ids]}}")
        if split not in splits:
            raise DataError(f"{where} has no split {split!r}; it has: {', '.join(splits)} (or use split='all')")
        return [str(s) for s in splits[split]]

    def __len__(self) -> int:
        return len(self.ids)

    def _resize(self, array: np.ndarray, nearest: bool) -> np.ndarray:
        size = self.image_size
        if size is None or array.shape[:2] == (size, size):
            return array
        return cv2.resize(array, (size, size), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)

    def _chosen(self) -> tuple[list[str], list[int]]:
        """The dataset's views that fill the slots, and their indices among the views it holds."""
        if self.draw == "named":
            return list(self.views), [self.stored.index(v) if v in self.stored else -1 for v in self.views]
        n = len(self.views)
        index = torch.randperm(len(self.stored))[:n].tolist() if self.draw == "random" else list(range(n))
        return [self.stored[i] for i in index], index

    def _camera(self, sid: str, meta: dict, view: str, image: np.ndarray) -> Camera:
        stored = meta.get("cameras", {}).get(view) if isinstance(meta.get("cameras"), dict) else None
        if stored is not None:
            camera = Camera.from_json(stored, f"sample {sid}: meta.json cameras.{view}")
        elif view in VIEWS:
            camera = view_camera(view, image.shape[1])
        else:
            raise DataError(f"sample {sid}: view {view!r} has no camera (meta.json has no cameras.{view}, and it is "
                            f"not one of the conventions' five views)")
        if (camera.width, camera.height) != (image.shape[1], image.shape[0]):
            raise DataError(f"sample {sid}: meta.json's camera of view {view!r} is {camera.width}x{camera.height}, "
                            f"its image {image.shape[1]}x{image.shape[0]}")
        size = self.image_size
        return camera if size is None else camera.resized(size, size)

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        index, count = key if isinstance(key, tuple) else (key, None)
        sid = self.ids[index]
        chosen, slots = self._chosen()
        names = self.views
        if count is not None:
            chosen, slots, names = chosen[:count], slots[:count], names[:count]
        sample = layout.read_sample(self.root, sid, chosen, load_points=self.load_points)
        shapes = {sample.images[v].shape for v in chosen}
        if len(shapes) > 1 and self.image_size is None:
            raise DataError(f"sample {sid}: its views differ in size ({', '.join(map(str, sorted(shapes)))}); "
                            f"pass image_size= to resize them to one")
        cameras = cameras_tensor([self._camera(sid, sample.meta, v, sample.images[v]) for v in chosen])
        images = torch.from_numpy(np.stack([self._resize(sample.images[v], False) for v in chosen]))
        images = images.permute(0, 3, 1, 2).contiguous()
        masks = torch.from_numpy(np.stack([self._resize(sample.masks[v], True) > 127 for v in chosen]))
        voxels, points = sample.voxels, sample.points
        if self.augment is not None:
            images, masks, voxels, points = self.augment.turn(names, images, masks, voxels, points)
            images, masks = self.augment(images, masks)
        return {
            "id": sid,
            "images": normalize(images),
            "masks": masks,
            "voxels": torch.from_numpy(voxels.astype(np.float32)),
            "points": torch.from_numpy(points),
            "kind": str(sample.meta.get("kind", "unknown")),
            "views": tuple(names),
            "meta": sample.meta,
            "cameras": cameras,
            "renderings": torch.tensor(slots, dtype=torch.long),
        }


def collate_views(items: Sequence[dict]) -> dict:
    """Stack items into a batch; all must share the same views (names and order) and shapes."""
    views = items[0]["views"]
    for item in items:
        if item["views"] != views:
            raise DataError(f"samples {items[0]['id']} and {item['id']} have different views "
                            f"({', '.join(views)} vs {', '.join(item['views'])}); a batch needs one set")

    def stack(key: str) -> torch.Tensor:
        try:
            return torch.stack([item[key] for item in items])
        except RuntimeError as e:
            sizes = ", ".join(f"{item['id']}: {tuple(item[key].shape)}" for item in items)
            raise DataError(f"cannot batch '{key}' of different shapes ({sizes})") from e

    batch = {
        "ids": [item["id"] for item in items],
        "images": stack("images"),
        "masks": stack("masks"),
        "voxels": stack("voxels"),
        "points": stack("points"),
        "kinds": [item["kind"] for item in items],
        "views": views,
        "meta": [item["meta"] for item in items],
    }
    # Tensors a dataset source adds beyond the contract (R2N2's per-view cameras) stack alike.
    for key in items[0].keys() - batch.keys() - {"id", "kind"}:
        batch[key] = stack(key)
    return batch
