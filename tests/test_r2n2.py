"""The r2n2_shapenet source on a fixture in exactly the 3D-R2N2 layout (tests/r2n2_fixture.py)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from recon.core import (
    CAMERA_DIM,
    Camera,
    DataError,
    PipelineError,
    collate_views,
    denormalize,
    load_pipeline,
    visual_hull_through,
)
from recon.core.outputs.binvox import read_binvox, write_binvox
from recon.core.run.datasets import dataset_root, ensure_dataset, open_split
from recon.plugins.datasets.r2n2_shapenet import (
    R2N2Dataset,
    from_conventions,
    loading_rate,
    to_conventions,
)

from r2n2_fixture import CATEGORIES, SIZE, blender_camera, build_fixture


@pytest.fixture(scope="module")
def fixture_root(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("r2n2")
    return root, build_fixture(root)


@pytest.fixture
def fresh_root(tmp_path) -> Path:
    build_fixture(tmp_path, per_category=2)
    return tmp_path


def views_of(n: int) -> str:
    return "data.views=[" + ", ".join(f"r2n2_{i:02d}" for i in range(n)) + "]"


def spec_for(root: Path, *extra: str, views: int = 3):
    return load_pipeline("enhanced_pix2vox_shapenet", [
        f"data.root={root}", f"data.source.params.views={views}", views_of(views), "data.num_workers=0", *extra,
    ])


# The axes -------------------------------------------------------------------------------------

def test_axis_order_is_a_rotation_taking_r2n2_up_to_z():
    grid = np.random.default_rng(0).random((8, 8, 8)) > 0.7
    ours = to_conventions(grid)
    # +90 degrees about x: a rotation by construction, so no object comes out mirrored.
    assert np.array_equal(ours, np.rot90(grid, 1, axes=(1, 2)))
    assert np.array_equal(from_conventions(ours), grid)
    column = np.zeros((8, 8, 8), bool)
    column[2, :, 5] = True  # along R2N2's up (model y)
    assert np.array_equal(np.argwhere(to_conventions(column))[:, [0, 1]], np.tile([2, 8 - 1 - 5], (8, 1)))
    assert (np.argwhere(to_conventions(column))[:, 2] == np.arange(8)).all()  # now along z


def test_voxels_come_back_in_recon_axes(fixture_root):
    root, truth = fixture_root
    spec = spec_for(root)
    test = open_split(spec, root, "test")
    for i in range(len(test)):
        item = test[i]
        assert np.array_equal(item["voxels"].numpy() > 0.5, truth[item["id"]])
    # The file itself holds R2N2's axes: the model's up is its second index.
    sid = test[0]["id"]
    raw = read_binvox(root / "ShapeNetVox32" / sid / "model.binvox").voxels
    assert np.array_equal(raw, from_conventions(truth[sid])) and not np.array_equal(raw, truth[sid])


def test_silhouettes_agree_with_the_voxels_through_the_cameras(fixture_root):
    """Each view's mask covers the voxel centres projected through its camera; the unpermuted grid does not."""
    root, _ = fixture_root
    spec = spec_for(root, "data.image_size=137", "data.source.params.crop=null")
    item = open_split(spec, root, "train")[0]
    centres = (np.argwhere(item["voxels"].numpy() > 0.5) + 0.5) / 32 - 0.5
    raw = (np.argwhere(from_conventions(item["voxels"].numpy() > 0.5)) + 0.5) / 32 - 0.5

    def inside(points: np.ndarray, camera: Camera, mask: np.ndarray) -> float:
        uv, _ = camera.project(points)
        col, row = np.rint(uv).astype(int).clip(0, SIZE - 1).T
        return float(mask[row, col].mean())

    for v in range(item["masks"].shape[0]):
        mask, camera = item["masks"][v].numpy(), Camera.from_vector(item["cameras"][v].numpy())
        assert inside(centres, camera, mask) > 0.97
        assert inside(raw, camera, mask) < 0.9


def test_the_sources_cameras_are_the_renderers(fixture_root):
    """Against the fixture's cameras, written from 3D-R2N2's Blender setup (the -sin az sign, the
    default lens), and through the Pix2Vox crop and a resize."""
    root, _ = fixture_root
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, (64, 3))
    for extra, (left, size) in ((["data.image_size=137", "data.source.params.crop=null"], (0, 137)),
                                (["data.image_size=64"], (4, 128))):
        item = open_split(spec_for(root, *extra), root, "test")[0]
        folder = root / "ShapeNetRendering" / item["meta"]["taxonomy_id"] / item["meta"]["model_id"] / "rendering"
        lines = (folder / "rendering_metadata.txt").read_text().splitlines()
        for v, rendering in enumerate(item["renderings"].tolist()):
            az, el, _, ratio, _ = (float(x) for x in lines[rendering].split())
            K, R, t = blender_camera(az, el, ratio)
            cam = points @ R.T + t
            expected = (cam[:, :2] / cam[:, 2:] * np.diag(K)[:2] + K[:2, 2] - left + 0.5) * 64 / size - 0.5
            if size == 137:
                expected = cam[:, :2] / cam[:, 2:] * np.diag(K)[:2] + K[:2, 2]
            got, depth = Camera.from_vector(item["cameras"][v].numpy()).project(points)
            np.testing.assert_allclose(got, expected, atol=1e-3)
            np.testing.assert_allclose(depth, cam[:, 2], atol=1e-5)


# Items and batches -----------------------------------------------------------------------------

def test_items_follow_the_batch_contract_with_cameras(fixture_root):
    root, _ = fixture_root
    spec = spec_for(root, "data.image_size=64")
    test = open_split(spec, root, "test")
    batch = collate_views([test[0], test[1]])
    assert batch["images"].shape == (2, 3, 3, 64, 64) and batch["images"].dtype == torch.float32
    assert batch["masks"].shape == (2, 3, 64, 64) and batch["masks"].dtype == torch.bool
    assert batch["voxels"].shape == (2, 32, 32, 32)
    assert batch["cameras"].shape == (2, 3, CAMERA_DIM) and batch["cameras"].dtype == torch.float32
    assert batch["renderings"].tolist() == [[0, 1, 2], [0, 1, 2]]  # the first n at evaluation
    assert batch["views"] == ("r2n2_00", "r2n2_01", "r2n2_02")
    assert sorted(batch["kinds"]) == ["cone", "pyramid"]
    assert batch["meta"][0]["taxonomy_id"] in CATEGORIES
    # Background: Pix2Vox's fixed 240 at evaluation, under alpha 0 (but at the resized edges).
    rgb = denormalize(batch["images"][0, 0])
    background = ~batch["masks"][0, 0]
    assert ((rgb[:, background] - 240 / 255).abs() < 0.01).float().mean() > 0.95


def test_training_draws_random_renderings_and_backgrounds(fixture_root):
    root, _ = fixture_root
    train = open_split(spec_for(root, "data.image_size=32"), root, "train")
    torch.manual_seed(0)
    drawn = [tuple(train[0]["renderings"].tolist()) for _ in range(6)]
    assert len(set(drawn)) > 1 and all(len(set(d)) == 3 for d in drawn)


def test_symmetries_are_refused_for_perspective_views(fixture_root):
    root, _ = fixture_root
    spec = spec_for(root, "data.image_size=32", "data.augment.symmetries.p=1.0")
    with pytest.raises(DataError, match="r2n2_shapenet's views are perspective cameras with no such turns"):
        open_split(spec, root, "train", augment=True)
    assert len(open_split(spec, root, "test")) > 0  # not augmented: nothing to refuse


def test_view_count_and_views_must_agree(fixture_root):
    root, _ = fixture_root
    spec = load_pipeline("enhanced_pix2vox_shapenet", [f"data.root={root}", "data.source.params.views=3"])
    with pytest.raises(PipelineError, match=r"set data.views: \[r2n2_00, r2n2_01, r2n2_02\]"):
        open_split(spec, root, "test")


def test_the_true_masks_carve_the_voxels_through_the_cameras(fixture_root):
    """The visual hull of a sample's 24 true masks through the source's cameras holds the object
    and little more: the cameras, the crop and the voxel mapping agree."""
    root, _ = fixture_root
    spec = spec_for(root, "data.image_size=128", views=24)  # the crop, not resized: masks as rendered
    item = open_split(spec, root, "test")[0]
    hull = visual_hull_through(item["masks"][None], item["cameras"][None], 32)[0].numpy()
    truth = item["voxels"].numpy() > 0.5
    # The object stays (a voxel whose centre is a pixel's width inside an edge may go in one of 24 views) ...
    assert (hull & truth).sum() / truth.sum() > 0.95
    assert (hull & truth).sum() / (hull | truth).sum() > 0.7  # ... and 24 views carve most of the rest


# Training and evaluation through the plugin -----------------------------------------------------

TINY = [
    "data.image_size=32", "model.encoder.params={arch: resnet18, weights: none, output: pooled}",
    "model.fuser.params.hidden=16", "model.decoder.params={resolution: 32, hidden: 32, base: 8, channels: [8, 4]}",
    "train.epochs=1", "train.batch_size=2", "train.accumulation_steps=1", "train.max_steps_per_epoch=1",
    "train.device=cpu", "train.amp=false", "eval.batch_size=2", "eval.report_samples=1",
]


def test_train_one_step_and_evaluate_per_category(fixture_root, tmp_path):
    from recon.core.engine.train import start
    from recon.core.evaluation.evaluate import evaluate_checkpoint

    root, _ = fixture_root
    spec = spec_for(root, *TINY)
    assert dataset_root(spec) == root
    trainer = start(spec, ensure_dataset(spec, root, progress=False), tmp_path / "run", quiet=True)
    assert (len(trainer.train_set), len(trainer.val_set)) == (4, 2)
    result = trainer.fit()
    assert result.epochs == 1

    report = evaluate_checkpoint(result.run.best, quiet=True).report
    assert report["samples"] == 2 and report["dataset"] == str(root)
    assert set(report["per_kind"]) == {"cone", "pyramid"}
    assert all(0.0 <= k["iou"] <= 1.0 and k["samples"] == 1 for k in report["per_kind"].values())
    assert set(report["sweep"]["raw"]) == {"0.2", "0.3", "0.4", "0.5"}
    assert report["threshold"] in (0.2, 0.3, 0.4, 0.5)
    assert set(report["per_views"]) == {"1", "2", "3"}


LIFT_TINY = [
    "data.image_size=32", "data.source.params.views=3", "data.views=[r2n2_00, r2n2_01, r2n2_02]",
    "data.train_views=[1, 3]", "data.val_views=[1, 3]", "data.num_workers=0",
    "model.encoder.params={channels: [4, 8, 8], stride: 2, out_channels: 6, image: true, context: true}",
    "model.fuser.params.resolution=16", "model.decoder.params={resolution: 32, channels: [4, 8], depth: 1}",
    "train.epochs=1", "train.batch_size=2", "train.max_steps_per_epoch=2", "train.device=cpu", "train.amp=false",
    "eval.batch_size=2", "eval.report_samples=1",
]


def test_recon_lift_shapenet_trains_through_the_renderings_cameras_and_evaluates_by_view_count(fixture_root,
                                                                                               tmp_path, monkeypatch):
    from recon.core.engine.train import start
    from recon.core.evaluation.evaluate import evaluate_checkpoint

    root, _ = fixture_root
    spec = load_pipeline("recon_lift_shapenet", [f"data.root={root}", *LIFT_TINY])
    trainer = start(spec, ensure_dataset(spec, root, progress=False), tmp_path / "run", quiet=True)
    read, asked = R2N2Dataset.__getitem__, []

    def recorded(self, key):
        asked.append((self.train, key))
        return read(self, key)

    monkeypatch.setattr(R2N2Dataset, "__getitem__", recorded)
    result = trainer.fit()
    assert result.epochs == 1 and np.isfinite(result.best_val_iou)
    # Both val passes (the epoch's, then the threshold's after post-processing) read each val sample once,
    # with 1 and 2 of its views: the two samples' shares of [1, 3].
    val = [key for train, key in asked if not train]
    assert len(val) == 4 and sorted(val[:2]) == sorted(val[2:]) and sorted(k for _, k in val[:2]) == [1, 2]
    report = evaluate_checkpoint(result.run.best, quiet=True).report
    assert set(report["per_kind"]) == {"cone", "pyramid"} and set(report["per_views"]) == {"1", "2", "3"}


# Clear messages ---------------------------------------------------------------------------------

def test_missing_dataset_says_what_to_put_where(tmp_path):
    spec = spec_for(tmp_path / "nowhere")
    with pytest.raises(DataError) as e:
        ensure_dataset(spec, tmp_path / "nowhere")
    message = str(e.value)
    assert "ShapeNetRendering" in message and "ShapeNetVox32" in message and "ShapeNet.json" in message
    assert "never downloads" in message


def first_model(root: Path, split: str = "train") -> tuple[str, str, Path]:
    taxonomy = json.loads((root / "ShapeNet.json").read_text())
    tid, mid = taxonomy[0]["taxonomy_id"], taxonomy[0][split][0]
    return tid, mid, root / "ShapeNetRendering" / tid / mid / "rendering"


def test_missing_view_is_named(fresh_root):
    tid, mid, folder = first_model(fresh_root)
    (folder / "02.png").unlink()
    with pytest.raises(DataError, match=rf"model {tid}/{mid} .*view .*02\.png is missing.*skip_missing"):
        open_split(spec_for(fresh_root), fresh_root, "train")


def test_malformed_metadata_line_is_named(fresh_root):
    _, _, folder = first_model(fresh_root)
    path = folder / "rendering_metadata.txt"
    lines = path.read_text().splitlines()
    lines[3] = "12.5 twenty 0 0.7 25"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"rendering_metadata\.txt:4: '12\.5 twenty 0 0\.7 25' is not a metadata line"):
        open_split(spec_for(fresh_root), fresh_root, "train")


def test_listed_model_absent_on_disk_is_named_or_skipped(fresh_root):
    taxonomy = json.loads((fresh_root / "ShapeNet.json").read_text())
    taxonomy[1]["train"].append("ghost")
    (fresh_root / "ShapeNet.json").write_text(json.dumps(taxonomy))
    with pytest.raises(DataError, match=r"model 90000002/ghost \(pyramid\): .*ghost/rendering is missing.*train split"):
        open_split(spec_for(fresh_root), fresh_root, "train")

    with pytest.warns(UserWarning, match=r"skipped 1 of 5 train models .*ghost"):
        train = open_split(spec_for(fresh_root, "data.source.params.skip_missing=true"), fresh_root, "train")
    assert len(train) == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to skip: no warning
        open_split(spec_for(fresh_root, "data.source.params.skip_missing=true"), fresh_root, "val")


def test_voxels_of_another_resolution_are_refused(fresh_root):
    tid, mid, _ = first_model(fresh_root)
    write_binvox(fresh_root / "ShapeNetVox32" / tid / mid / "model.binvox", np.zeros((16, 16, 16), bool))
    train = open_split(spec_for(fresh_root), fresh_root, "train")
    with pytest.raises(DataError, match=r"model\.binvox is 16\^3; the pipeline's data\.resolution is 32"):
        train[0]


def test_loading_rate_is_measured(fixture_root):
    root, _ = fixture_root
    assert loading_rate(open_split(spec_for(root, "data.image_size=32"), root, "test"), samples=2) > 0
