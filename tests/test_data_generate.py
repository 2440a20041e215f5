"""The synthetic generator: conventions, quality of every kind and pose, determinism, resume, split."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from recon.core.config.data import SHAPE_KINDS, DataSpec
from recon.core.contracts.errors import DataError, PipelineError
from recon.core.contracts.geometry import (
    VIEW_NAMES,
    project_mask,
    resize_mask,
    world_to_image,
)
from recon.core.data import generate_dataset, layout
from recon.core.data.generator import Settings, generate_sample
from recon.core.data.points import surface_mesh
from recon.core.data.pose import Pose, random_pose
from recon.core.data.render import random_appearance, render_view
from recon.core.data.shapes import random_shape
from recon.core.data.voxelize import voxelize_exact

TINY = dict(samples=6, resolution=16, image_size=32)


def _iou(a, b):
    return np.logical_and(a, b).sum() / max(np.logical_or(a, b).sum(), 1)


def test_front_mask_is_the_conventions_formula_at_grid_size():
    s = Settings.of(DataSpec(resolution=32, image_size=32, pose="any"))
    for i in range(4):
        sample = generate_sample(s, i)
        front = np.flipud(sample.voxels.any(axis=1).T)
        assert _iou(sample.masks["front"] > 0, front) > 0.95


def test_an_off_centre_cone_lands_on_the_right_side_of_every_view():
    """A cone, apex up, pushed to +x, -y (towards the front camera) and +z."""
    shape = random_shape("cone", np.random.default_rng(0))
    pose = Pose(np.array([1.0, 0, 0, 0]), 0.35, np.array([0.25, -0.2, 0.1]))
    size = 64
    look = random_appearance(np.random.default_rng(1))
    # (expected column half, expected row half): the centre's image coordinates by CONVENTIONS
    expect = {"front": ("right", "top"), "back": ("left", "top"), "left": ("right", "top"),
              "right": ("left", "top"), "top": ("right", "bottom")}
    voxels = voxelize_exact(shape, pose, 32)
    for view, (col_half, row_half) in expect.items():
        _, mask = render_view(shape, pose, look, view, size, np.random.default_rng(2))
        rows, cols = np.nonzero(mask)
        assert (cols.mean() > size / 2) == (col_half == "right"), view
        assert (rows.mean() < size / 2) == (row_half == "top"), view
        u, v, _ = world_to_image(pose.translation, view)
        assert cols.mean() == pytest.approx((u + 1) / 2 * size, abs=3), view
        if view != "top":  # the cone narrows upwards: fewer object pixels in its top rows
            top_row, bottom_row = rows.min(), rows.max()
            assert (mask[top_row + 2] > 0).sum() < (mask[bottom_row - 2] > 0).sum(), view
        assert _iou(resize_mask(mask, 32), project_mask(voxels, view)) > 0.8, view  # flipped: ~0
    i, j, k = np.nonzero(voxels)
    assert i.mean() > 16 and j.mean() < 16 and k.mean() > 16


@pytest.mark.parametrize("pose", ["none", "yaw", "any"])
def test_masks_agree_with_voxels_and_points_lie_on_the_surface(pose):
    # At the default 64^3 (224 px would be slower; 160 px keeps a non-integer pixels per voxel
    # like 224/64) each kind once per pose.
    s = Settings.of(DataSpec(resolution=64, image_size=160, pose=pose))
    ious = []
    for i, kind in enumerate(SHAPE_KINDS):
        sample = generate_sample(s, i)
        assert sample.meta["kind"] == kind
        per_view = [_iou(resize_mask(sample.masks[v], 64), project_mask(sample.voxels, v)) for v in VIEW_NAMES]
        assert min(per_view) >= 0.93, (kind, per_view)
        ious += per_view
        near = ndimage.binary_dilation(sample.voxels, structure=np.ones((3, 3, 3), bool))
        idx = np.clip(np.floor((sample.points + 0.5) * 64).astype(int), 0, 63)
        assert near[idx[:, 0], idx[:, 1], idx[:, 2]].mean() >= 0.985, kind
        assert sample.points.dtype == np.float32 and sample.points.shape == (2048, 3)
        assert np.abs(sample.points).max() < 0.5
    assert np.mean(ious) >= 0.98


@pytest.mark.parametrize("kind", SHAPE_KINDS)
def test_points_are_on_the_sdf_surface_and_spread_by_area(kind):
    rng = np.random.default_rng(3)
    shape = random_shape(kind, rng)
    from recon.core.data.points import sample_surface

    pts = sample_surface(shape, surface_mesh(shape), 4000, rng)
    assert np.abs(shape.sdf(pts)).max() < 2e-3
    # uniform by area: the two halves split by any plane through the centre of a symmetric
    # shape hold about the same share; x is a symmetry plane of every kind
    assert abs((pts[:, 0] > 0).mean() - 0.5) < 0.04


def test_shapes_stay_inside_the_cube():
    for i in range(16):
        rng = np.random.default_rng([5, i])
        shape = random_shape(SHAPE_KINDS[i % 8], rng)
        verts = surface_mesh(shape)[0]
        pose = random_pose(rng, "any", verts)
        assert np.abs(pose.to_world(verts)).max() <= 0.5


def test_kinds_are_balanced_and_a_subset_can_be_chosen(tmp_path):
    root = generate_dataset(tmp_path / "d", samples=11, resolution=16, image_size=32, workers=0,
                            progress=False, kinds=["cube", "torus", "cone"])
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["counts"] == {"cube": 4, "torus": 4, "cone": 3}
    kinds = [json.loads((root / "samples" / sid / "meta.json").read_text())["kind"] for sid in layout.sample_ids(root)]
    assert sorted(set(kinds)) == ["cone", "cube", "torus"]
    assert max(map(kinds.count, set(kinds))) - min(map(kinds.count, set(kinds))) <= 1


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_and_parallel_equals_serial(tmp_path):
    a = generate_dataset(tmp_path / "a", **TINY, workers=0, progress=False)
    b = generate_dataset(tmp_path / "b", **TINY, workers=2, progress=False)
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys() and len(fa) == 6 * 13 + 1
    assert all(fa[k] == fb[k] for k in fa)
    c = generate_dataset(tmp_path / "c", **{**TINY, "seed": 1}, workers=0, progress=False)
    assert _files(c)["samples/000000/front.png"] != fa["samples/000000/front.png"]


def test_rerun_keeps_complete_samples_and_redoes_partial_ones(tmp_path):
    root = generate_dataset(tmp_path / "d", **TINY, workers=0, progress=False)
    before = _files(root)
    samples = root / "samples"
    (samples / "000003" / "voxels.npy").unlink()  # a sample missing a file
    shutil.rmtree(samples / "000004")
    (samples / ".tmp-000004-999").mkdir()  # a half-written temporary folder
    (samples / ".tmp-000004-999" / "front.png").write_bytes(b"\x89PNG")
    keep = samples / "000001" / "meta.json"
    stamp = keep.stat().st_mtime_ns
    generate_dataset(root, **TINY, workers=0, progress=False)
    assert _files(root) == before
    assert keep.stat().st_mtime_ns == stamp  # complete samples are not rewritten
    # other settings make other samples: refused, then replaced when asked
    with pytest.raises(DataError, match="holds a dataset of other settings: image_size 32, where you asked for "
                                        "image_size 48. To replace it, add --overwrite"):
        generate_dataset(root, **{**TINY, "image_size": 48}, workers=0, progress=False)
    generate_dataset(root, **{**TINY, "image_size": 48}, workers=0, progress=False, overwrite=True)
    assert layout.read_png(root, "000001", "front.png", True).shape == (48, 48, 3)


def test_split_is_stratified_disjoint_and_complete(tmp_path):
    spec = DataSpec(samples=80, resolution=16, image_size=16)
    from recon.core.data.generator import manifest_for

    manifest = manifest_for(spec)
    split = manifest["split"]
    ids = [layout.sample_id(i) for i in range(80)]
    assert sorted(split["train"] + split["val"] + split["test"]) == ids
    assert (len(split["train"]), len(split["val"]), len(split["test"])) == (64, 8, 8)
    s = Settings.of(spec)
    for name, share in (("train", 8), ("val", 1), ("test", 1)):
        kinds = [s.kind_of(int(sid)) for sid in split[name]]
        assert all(kinds.count(k) == share for k in SHAPE_KINDS), name
    assert manifest_for(spec)["split"] == split
    assert manifest_for(spec.model_copy(update={"seed": 1}))["split"] != split


def test_paper_voxelizer_is_solid_and_close_to_exact():
    exact = generate_sample(Settings.of(DataSpec(resolution=32, image_size=32)), 2)
    paper = generate_sample(Settings.of(DataSpec(resolution=32, image_size=32, voxelizer="paper")), 2)
    assert paper.voxels.dtype == bool
    assert ndimage.binary_fill_holes(paper.voxels).sum() == paper.voxels.sum()
    assert _iou(paper.voxels, exact.voxels) > 0.75


def test_bad_override_is_a_user_error(tmp_path):
    with pytest.raises(PipelineError, match="data.resolution"):
        generate_dataset(tmp_path, resolution=48, progress=False)
    with pytest.raises(PipelineError, match="unknown shape kind 'pyramidd'"):
        generate_dataset(tmp_path, kinds=["pyramidd"], progress=False)
