"""The generator's camera rigs and datasets of perspective views: cameras written per sample,
masks that agree with the voxels through them, views drawn for the slots, k views a batch."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from recon.core import R2N2_DISTANCE, Camera, generate_dataset, load_pipeline
from recon.core.data import layout
from recon.core.data.check import check_dataset
from recon.core.data.rigs import R2N2_ELEVATION, R2N2_RATIO, sphere_cameras
from recon.core.run.datasets import open_split
from recon.core.run.loader import SpreadViewCounts, make_loader

SMALL = ["data.image_size=32", "data.resolution=16", "data.samples=8", "data.points=16", "data.num_workers=0",
         "data.split={train: 0.5, val: 0.25, test: 0.25}"]


def rig_spec(root: Path, rig: str = "{type: r2n2, views: 6}", views: int = 3, *extra: str):
    prefix = "sphere" if "sphere" in rig else "r2n2"
    names = ", ".join(f"{prefix}_{i:02d}" for i in range(views))
    settings = [f"data.root={root}", f"data.rig={rig}", f"data.views=[{names}]", "data.view_draw=random"]
    return load_pipeline("enhanced_pix2vox_cpu", SMALL + settings + list(extra))


@pytest.fixture(scope="module")
def r2n2_rig(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rig")
    generate_dataset(root, rig_spec(root).data, progress=False, workers=1)
    return root


def test_the_r2n2_rig_writes_each_views_camera_beside_its_images(r2n2_rig):
    sid = layout.sample_ids(r2n2_rig)[0]
    meta = json.loads((r2n2_rig / layout.SAMPLES / sid / layout.META).read_text())
    views = [f"r2n2_{i:02d}" for i in range(6)]
    assert sorted(meta["cameras"]) == views and meta["settings"]["rig"]["type"] == "r2n2"
    for view in views:
        assert (r2n2_rig / layout.SAMPLES / sid / f"{view}.png").is_file()
        assert (r2n2_rig / layout.SAMPLES / sid / f"{view}_mask.png").is_file()
        raw = meta["cameras"][view]
        assert set(raw) == {"model", "K", "R", "t", "width", "height"} and raw["model"] == "pinhole"
        camera = Camera.from_json(raw)
        centre = camera.centre
        distance = float(np.linalg.norm(centre))
        elevation = math.degrees(math.asin(centre[2] / distance))
        assert R2N2_ELEVATION[0] - 1e-6 <= elevation <= R2N2_ELEVATION[1] + 1e-6
        assert R2N2_RATIO[0] * R2N2_DISTANCE - 1e-6 <= distance <= R2N2_RATIO[1] * R2N2_DISTANCE + 1e-6
        assert np.allclose(camera.project(np.zeros((1, 3)))[0], [[15.5, 15.5]])  # looking at the cube's centre
    assert json.loads((r2n2_rig / layout.MANIFEST).read_text())["views"] == views


def test_the_five_views_samples_store_no_cameras_as_before_rigs(tmp_path):
    spec = load_pipeline("enhanced_pix2vox_cpu", SMALL + [f"data.root={tmp_path}"])
    generate_dataset(tmp_path, spec.data, progress=False, workers=1)
    meta = json.loads((tmp_path / layout.SAMPLES / layout.sample_ids(tmp_path)[0] / layout.META).read_text())
    assert "cameras" not in meta and "rig" not in meta["settings"]


def digest(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted((root / layout.SAMPLES).rglob("*")):
        if path.is_file():
            h.update(path.name.encode() + path.read_bytes())
    return h.hexdigest()


def test_a_rig_dataset_passes_the_check_and_is_the_same_bytes_for_a_seed(r2n2_rig, tmp_path):
    assert check_dataset(r2n2_rig) == []
    again = tmp_path / "again"
    generate_dataset(again, rig_spec(again).data, progress=False, workers=2)
    assert digest(again) == digest(r2n2_rig)


def test_the_check_catches_a_camera_that_does_not_see_what_its_mask_shows(r2n2_rig, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(r2n2_rig, copy)
    sid = layout.sample_ids(copy)[0]
    path = copy / layout.SAMPLES / sid / layout.META
    meta = json.loads(path.read_text())
    # Another view's camera: a pose from another azimuth.
    meta["cameras"]["r2n2_00"] = meta["cameras"]["r2n2_03"]
    path.write_text(json.dumps(meta))
    problems = [str(p) for p in check_dataset(copy)]
    assert any(f"sample {sid} r2n2_00_mask.png: disagrees with the projection of voxels.npy" in p for p in problems)


def test_sphere_cameras_spread_over_the_sphere_and_look_at_the_centre():
    cameras = sphere_cameras(12, distance=2.5, focal=40.0, size=32)
    centres = np.stack([c.centre for c in cameras])
    assert np.allclose(np.linalg.norm(centres, axis=1), 2.5)
    assert abs(centres[:, 2].mean()) < 1e-9  # as many above the equator as below
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1) + np.eye(12) * 10
    assert gaps.min() > 1.0  # no two cameras bunched together
    for camera in cameras:
        assert np.allclose(camera.project(np.zeros((1, 3)))[0], [[15.5, 15.5]])


def test_training_fills_the_slots_with_random_views_and_evaluation_with_the_first(r2n2_rig):
    spec = rig_spec(r2n2_rig)
    test = open_split(spec, r2n2_rig, "test")
    item = test[0]
    assert item["views"] == ("r2n2_00", "r2n2_01", "r2n2_02") and item["renderings"].tolist() == [0, 1, 2]
    meta = item["meta"]
    for v in range(3):  # each slot's camera is its view's, as the images are resized (here: not)
        stored = Camera.from_json(meta["cameras"][f"r2n2_{v:02d}"])
        assert np.allclose(Camera.from_vector(item["cameras"][v].numpy()).K, stored.K, atol=1e-4)
    train = open_split(spec, r2n2_rig, "train", augment=True)
    torch.manual_seed(0)
    drawn = {tuple(train[0]["renderings"].tolist()) for _ in range(8)}
    assert len(drawn) > 1 and all(len(set(d)) == 3 and max(d) < 6 for d in drawn)


def test_the_cameras_follow_the_images_resize(r2n2_rig):
    small = open_split(rig_spec(r2n2_rig, "{type: r2n2, views: 6}", 3, "data.image_size=16"), r2n2_rig, "test")[0]
    full = open_split(rig_spec(r2n2_rig), r2n2_rig, "test")[0]
    points = np.random.default_rng(0).uniform(-0.4, 0.4, (10, 3))
    uv_small = Camera.from_vector(small["cameras"][0].numpy()).project(points)[0]
    uv_full = Camera.from_vector(full["cameras"][0].numpy()).project(points)[0]
    np.testing.assert_allclose(uv_small, (uv_full + 0.5) / 2 - 0.5, atol=1e-4)


def test_each_training_batch_takes_k_views_drawn_again_alike_on_resume(r2n2_rig):
    spec = rig_spec(r2n2_rig, "{type: r2n2, views: 6}", 3, "data.train_views=[1, 3]")
    train = open_split(spec, r2n2_rig, "train", augment=True)
    assert train.view_counts == (1, 3)

    def counts(start=0):
        loader = make_loader(train, 1, 0, seed=3, epoch=2, shuffle=True, start=start)
        return [len(batch["views"]) for batch in loader]

    whole = counts()
    assert len(set(whole)) > 1 and all(1 <= k <= 3 for k in whole)
    assert counts() == whole and counts(start=2) == whole[2:]  # a resumed epoch draws the same k's
    assert open_split(spec, r2n2_rig, "test").view_counts is None  # evaluation takes all the slots


def test_validation_deals_the_served_view_counts_evenly_whatever_the_number_of_processes():
    whole = SpreadViewCounts(50, 4, (2, 6))
    items = [item for batch in whole for item in batch]
    assert sorted(i for i, _ in items) == list(range(50))  # every sample once
    assert all(len({k for _, k in batch}) == 1 and len(batch) <= 4 for batch in whole)  # one k a batch
    shares = np.bincount([k for _, k in items], minlength=7)[2:]
    assert shares.tolist() == [10] * 5
    ks = [k for _, k in sorted(items)]
    assert ks != sorted(ks) and ks != [2, 3, 4, 5, 6] * 10  # dealt over a permutation, not in the split's order
    shards = [item for rank in (0, 1, 2) for batch in SpreadViewCounts(50, 4, (2, 6), rank, 3) for item in batch]
    assert sorted(shards) == sorted(items)  # a sample takes the same k in any number of processes
    assert [b for b in SpreadViewCounts(5, 2)] == [[0, 1], [2, 3], [4]]
    assert [b for b in SpreadViewCounts(5, 2, None, 1, 2)] == [[1, 3]]


def test_val_views_reads_each_val_sample_with_its_share_of_the_views(r2n2_rig):
    spec = rig_spec(r2n2_rig, "{type: r2n2, views: 6}", 3, "data.val_views=[1, 3]")
    split = open_split(spec, r2n2_rig, "train")
    taken = {}
    for batch in make_loader(split, 2, 0, spread=spec.data.val_views):
        assert batch["images"].shape[1] == batch["cameras"].shape[1] == len(batch["views"])
        taken.update((sid, len(batch["views"])) for sid in batch["ids"])
    assert sorted(taken) == sorted(split.ids) and set(taken.values()) <= {1, 2, 3} and len(set(taken.values())) > 1


def test_rig_views_must_be_the_rigs_first(tmp_path):
    with pytest.raises(Exception, match="views must be the first of the r2n2 rig's views"):
        load_pipeline("enhanced_pix2vox_cpu", ["data.rig={type: r2n2}", "data.views=[r2n2_03]"])
    with pytest.raises(Exception, match="a sphere rig needs its number of views"):
        load_pipeline("enhanced_pix2vox_cpu", ["data.rig={type: sphere}"])
    with pytest.raises(Exception, match=r"train_views needs 1 <= low <= high <= 5"):
        load_pipeline("enhanced_pix2vox_cpu", ["data.train_views=[2, 7]"])
    with pytest.raises(Exception, match=r"val_views needs 1 <= low <= high <= 5 \(the number of views\), got \[0, 2\]"):
        load_pipeline("enhanced_pix2vox_cpu", ["data.val_views=[0, 2]"])
