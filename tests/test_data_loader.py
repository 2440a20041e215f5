"""MultiViewDataset, collate_views and augmentation over a tiny generated dataset."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from recon.core import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    MultiViewDataset,
    collate_views,
    denormalize,
    generate_dataset,
)
from recon.core.config.data import AugmentSpec
from recon.core.contracts.errors import DataError
from recon.core.data import layout


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return generate_dataset(tmp_path_factory.mktemp("ds") / "d", samples=10, resolution=16, image_size=32,
                            workers=0, progress=False)


@pytest.fixture()
def copy(root, tmp_path):
    return shutil.copytree(root, tmp_path / "d")


def test_item_shapes_dtypes_and_normalisation(root):
    ds = MultiViewDataset(root, "train")
    manifest = json.loads((root / "manifest.json").read_text())
    assert ds.ids == manifest["split"]["train"]
    item = ds[0]
    assert item["id"] == ds.ids[0] and item["views"] == ("front", "left", "right", "back", "top")
    assert item["images"].shape == (5, 3, 32, 32) and item["images"].dtype == torch.float32
    assert item["masks"].shape == (5, 32, 32) and item["masks"].dtype == torch.bool
    assert item["voxels"].shape == (16, 16, 16) and item["voxels"].dtype == torch.float32
    assert item["points"].shape == (2048, 3) and item["points"].dtype == torch.float32
    assert item["kind"] == item["meta"]["kind"]
    raw = layout.read_png(root, item["id"], "left.png", True)
    expected = (raw / 255.0 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    assert np.allclose(item["images"][1].permute(1, 2, 0).numpy(), expected, atol=1e-5)
    assert torch.allclose(
        denormalize(item["images"][1]) * 255, torch.from_numpy(raw).permute(2, 0, 1).float(), atol=1e-3
    )
    assert np.array_equal(item["masks"][4].numpy(), layout.read_png(root, item["id"], "top_mask.png", False) == 255)


def test_view_subset_and_order_and_resize(root):
    full = MultiViewDataset(root, "val")[0]
    two = MultiViewDataset(root, "val", views=["top", "front"], image_size=16, load_points=False)[0]
    assert two["views"] == ("top", "front") and two["images"].shape == (2, 3, 16, 16)
    small = torch.nn.functional.avg_pool2d(full["images"][[4, 0]], 2)
    assert torch.allclose(two["images"], small, atol=0.05)
    with pytest.raises(DataError, match="unknown view 'side'"):
        MultiViewDataset(root, views=["side"])


def test_collate_stacks_a_batch(root):
    ds = MultiViewDataset(root, "train", views=["front", "back"])
    batch = collate_views([ds[0], ds[1], ds[2]])
    assert batch["ids"] == ds.ids[:3] and batch["views"] == ("front", "back")
    assert batch["images"].shape == (3, 2, 3, 32, 32) and batch["masks"].shape == (3, 2, 32, 32)
    assert batch["voxels"].shape == (3, 16, 16, 16) and batch["points"].shape == (3, 2048, 3)
    assert len(batch["kinds"]) == 3 and len(batch["meta"]) == 3
    other = MultiViewDataset(root, "train", views=["back", "front"])[3]
    with pytest.raises(DataError, match="different views"):
        collate_views([ds[0], other])


def test_a_dataset_from_another_tool_loads(copy):
    # uint8 voxels, no meta.json, a manifest with nothing but the split
    sid = "000000"
    folder = copy / "samples" / sid
    np.save(folder / "voxels.npy", np.load(folder / "voxels.npy").astype(np.uint8))
    (folder / "meta.json").unlink()
    (copy / "manifest.json").write_text(json.dumps({"split": {"train": [sid], "val": [], "test": []}}))
    item = MultiViewDataset(copy, "train")[0]
    assert item["kind"] == "unknown" and item["voxels"].max() == 1.0 and item["meta"] == {}


def test_augmentation_changes_training_images_only(root):
    spec = AugmentSpec.model_validate(
        {
            "color_jitter": {"p": 1.0},
            "rotation": {"p": 1.0, "degrees": 20},
            "background_swap": {"p": 1.0},
            "erasing": {"p": 1.0},
            "resized_crop": {"p": 1.0},
            "affine": {"p": 1.0},
        }
    )
    plain = MultiViewDataset(root, "train")
    train = MultiViewDataset(root, "train", augment=spec)
    torch.manual_seed(0)
    a = train[0]
    torch.manual_seed(0)
    b = train[0]
    assert torch.equal(a["images"], b["images"]) and torch.equal(a["masks"], b["masks"])  # seeded: repeatable
    assert not torch.allclose(a["images"], plain[0]["images"])
    assert torch.equal(a["voxels"], plain[0]["voxels"])
    assert torch.equal(MultiViewDataset(root, "train", augment=AugmentSpec())[0]["images"], plain[0]["images"])


def test_background_swap_keeps_the_object(root):
    from recon.core.data.augment import Augmenter

    item = MultiViewDataset(root, "train")[0]
    raw = torch.from_numpy(np.stack([layout.read_png(root, item["id"], f"{v}.png", True) for v in item["views"]]))
    raw = raw.permute(0, 3, 1, 2)
    out, masks = Augmenter(AugmentSpec.model_validate({"background_swap": {"p": 1.0, "kinds": ["checks"]}}))(
        raw, item["masks"], torch.Generator().manual_seed(1)
    )
    inside = item["masks"][:, None].expand_as(raw)
    assert torch.equal(out[inside], raw[inside]) and torch.equal(masks, item["masks"])
    assert not torch.equal(out[~inside], raw[~inside])


def test_colour_jitter_per_sample_treats_every_view_alike():
    from recon.core.data.augment import Augmenter

    # Five copies of one random image: a per-sample jitter keeps them copies, a per-view one does not.
    image = torch.randint(0, 256, (1, 3, 12, 12), generator=torch.Generator().manual_seed(0), dtype=torch.uint8)
    images, masks = image.expand(5, -1, -1, -1).contiguous(), torch.zeros(5, 12, 12, dtype=torch.bool)
    for per, alike in (("sample", True), ("view", False)):
        spec = AugmentSpec.model_validate({"color_jitter": {"p": 1.0, "hue": 0.5, "per": per}})
        out, _ = Augmenter(spec)(images, masks, torch.Generator().manual_seed(3))
        assert not torch.equal(out[0], image[0])
        assert all(torch.equal(out[v], out[0]) for v in range(1, 5)) == alike, per
    with pytest.raises(ValueError, match="per"):
        AugmentSpec.model_validate({"color_jitter": {"per": "pixel"}})


def test_symmetries_turn_views_voxels_and_points_together(root):
    from recon.core.contracts.geometry import project_mask, resize_mask, view_symmetries

    def on_grid(grid, points):
        index = np.clip(np.floor((points.numpy() + 0.5) * grid.shape[0]).astype(int), 0, grid.shape[0] - 1)
        return grid[tuple(index.T)].mean()

    def agreement(grid, masks, views):
        return [
            (project_mask(grid, v) == resize_mask(masks[i].numpy(), grid.shape[0])).mean() for i, v in enumerate(views)
        ]

    plain = MultiViewDataset(root, "train", load_points=True)
    turned = MultiViewDataset(
        root, "train", augment=AugmentSpec.model_validate({"symmetries": {"p": 1.0}}), load_points=True
    )
    torch.manual_seed(0)
    items = [turned[i % len(turned)] for i in range(16)]
    moved = 0
    for item in items:
        original = plain.ids.index(item["id"])
        before = plain[original]
        grid = item["voxels"].numpy() > 0.5
        moved += not torch.equal(item["voxels"], before["voxels"])
        # The masks the renderer drew agree with the turned grid as well as the originals with theirs.
        assert (
            min(agreement(grid, item["masks"], item["views"]))
            >= min(agreement(before["voxels"].numpy() > 0.5, before["masks"], before["views"])) - 1e-9
        )
        # The surface points fall in occupied voxels of the turned grid as often as in the original's.
        assert on_grid(grid, item["points"]) == on_grid(before["voxels"].numpy() > 0.5, before["points"]) > 0.3
        assert sorted(item["images"].flatten().tolist()) == sorted(before["images"].flatten().tolist())
    assert moved >= 8  # 7 of the 8 turns move a sample
    assert len(view_symmetries(tuple(plain.views))) == 8


def test_symmetries_need_the_tables_views(root):
    spec = AugmentSpec.model_validate({"symmetries": {"p": 0.5}})
    with pytest.raises(DataError, match="data.augment.symmetries: view 'r2n2_00' has no camera"):
        MultiViewDataset(root, "train", views=["front", "r2n2_00"], augment=spec)


def test_augment_spec_rejects_typos():
    with pytest.raises(Exception, match="extra"):
        AugmentSpec.model_validate({"rotaton": {"p": 1}})


@pytest.mark.parametrize(
    "name, damage, expected",
    [
        ("front.png", "truncate", "truncated or not an image"),
        ("left_mask.png", "delete", "is missing"),
        ("voxels.npy", "garbage", "not a readable .npy"),
        ("pointcloud.npy", "wrong", "has shape"),
        ("meta.json", "garbage", "not valid JSON"),
    ],
)
def test_missing_or_corrupt_files_name_sample_and_file(copy, name, damage, expected):
    ds = MultiViewDataset(copy, "train")
    sid = ds.ids[0]
    path = copy / "samples" / sid / name
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    elif damage == "delete":
        path.unlink()
    elif damage == "garbage":
        path.write_bytes(b"not this")
    else:
        np.save(path, np.zeros((5, 2), np.float32))
    with pytest.raises(DataError) as err:
        ds[0]
    assert f"sample {sid}" in str(err.value) and name in str(err.value) and expected in str(err.value)


def test_missing_manifest_or_split_says_what_to_do(tmp_path, copy):
    with pytest.raises(DataError, match="manifest.json is missing"):
        MultiViewDataset(tmp_path / "nowhere")
    with pytest.raises(DataError, match="no split 'holdout'"):
        MultiViewDataset(copy, "holdout")
