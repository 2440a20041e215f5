"""A torch Dataset over any folder in the layout of docs/conventions.md, and its collate function.

Only what docs/conventions.md promises is relied on: manifest.json's ``split`` (and ``views`` when
present) and the files of each sample; voxels may be bool or uint8; meta.json is optional.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..config.data import AugmentSpec
from ..contracts.errors import DataError
from ..contracts.geometry import VIEW_NAMES, ViewError, check_views, view_symmetries
from ..contracts.images import normalize
from . import layout
from .augment import Augmenter


class MultiViewDataset(Dataset):
    """Samples of one split of a dataset folder.

    ``split``: train, val, test (from manifest.json) or all (every sample folder).
    ``views``: names in the order wanted (default: the manifest's views, else all five).
    ``augment``: applied to every item (pass it for training only). ``image_size``: resize
    views (and masks) to this square size when they differ.
    """

    def __init__(self, root: str | Path, split: str = "train", views: Sequence[str] | None = None,
                 augment: AugmentSpec | None = None, image_size: int | None = None, load_points: bool = True):
        self.root = Path(root)
        manifest = layout.read_manifest(self.root)
        self.ids = self._split_ids(manifest, split)
        try:
            self.views = check_views(views or manifest.get("views") or VIEW_NAMES)
        except ViewError as e:
            raise DataError(f"{self.root}: {e}") from e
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

    def __getitem__(self, index: int) -> dict:
        sid = self.ids[index]
        sample = layout.read_sample(self.root, sid, self.views, load_points=self.load_points)
        shapes = {sample.images[v].shape for v in self.views}
        if len(shapes) > 1 and self.image_size is None:
            raise DataError(f"sample {sid}: its views differ in size ({', '.join(map(str, sorted(shapes)))}); "
                            f"pass image_size= to resize them to one")
        images = torch.from_numpy(np.stack([self._resize(sample.images[v], False) for v in self.views]))
        images = images.permute(0, 3, 1, 2).contiguous()
        masks = torch.from_numpy(np.stack([self._resize(sample.masks[v], True) > 127 for v in self.views]))
        voxels, points = sample.voxels, sample.points
        if self.augment is not None:
            images, masks, voxels, points = self.augment.turn(self.views, images, masks, voxels, points)
            images, masks = self.augment(images, masks)
        return {
            "id": sid,
            "images": normalize(images),
            "masks": masks,
            "voxels": torch.from_numpy(voxels.astype(np.float32)),
            "points": torch.from_numpy(points),
            "kind": str(sample.meta.get("kind", "unknown")),
            "views": self.views,
            "meta": sample.meta,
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
