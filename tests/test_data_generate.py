"""The synthetic generator: conventions, quality of every kind and pose, determinism, resume, split."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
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
from recon.core.data import check_dataset, generate_dataset, layout
from recon.core.data.generator import Settings, generate_sample
from recon.core.data.points import surface_mesh
from recon.core.data.pose import Pose, random_pose
from recon.core.data.render import background, random_appearance, render_view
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
        _, mask = render_view(shape, pose, look, view, background(look.background, size, np.random.default_rng(2)))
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


# What generation keeps, replaces and refuses ---------------------------------------------------


def cli(*argv: str) -> int:
    from recon.core.cli import main

    return main(["data", "generate", "--resolution", "16", "--image-size", "32", "--workers", "0", *argv])


def test_case_2_another_dataset_in_the_folder_is_refused_and_replaced_only_with_overwrite(tmp_path, capsys):
    root = tmp_path / "d"
    assert cli("--out", str(root), "--samples", "12", "--seed", "1") == 0
    ours = root / "samples" / "000003" / "notes.txt"
    beyond = root / "samples" / "000010" / "notes.txt"
    for note in (ours, beyond):
        note.write_text("the user's")
    before = _files(root)
    capsys.readouterr()
    assert cli("--out", str(root), "--samples", "8", "--seed", "2") == 2
    assert (f"{root} holds a dataset of other settings: seed 1; samples 12, where you asked for seed 2; samples 8. "
            "To replace it, add --overwrite") in capsys.readouterr().err
    assert _files(root) == before  # nothing touched
    assert cli("--out", str(root), "--samples", "8", "--seed", "2", "--overwrite") == 0
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["samples"] == 8 and manifest["seed"] == 2 and not (root / layout.GENERATING).exists()
    assert ours.read_text() == beyond.read_text() == "the user's"  # the user's files stay, in kept and dropped samples
    assert layout.read_meta(root, "000003")["seed"] == 2
    assert sorted(layout.sample_ids(root)) == [layout.sample_id(i) for i in range(8)] + ["000010"]
    assert list((root / "samples" / "000010").iterdir()) == [beyond]
    # What is left of the old dataset is the user's folder, and data check says so.
    assert [(p.sample, p.message) for p in check_dataset(root)] == [
        ("000010", "samples/000010/ is in no split of manifest.json (left by another dataset?)")]


@pytest.mark.parametrize("overwrite", [(), ("--overwrite",)])
def test_case_2_a_folder_holding_what_is_not_recons_is_refused(tmp_path, capsys, overwrite):
    root = tmp_path / "thesis"
    root.mkdir()
    (root / "thesis.tex").write_text("the user's")
    (root / "manifest.json").write_text(json.dumps({"generator": "another tool"}))
    assert cli("--out", str(root), "--samples", "2", *overwrite) == 2
    assert (f"{root} holds manifest.json, thesis.tex, and no dataset of recon's generator"
            in capsys.readouterr().err)
    assert sorted(p.name for p in root.iterdir()) == ["manifest.json", "thesis.tex"]


def test_case_2_an_interrupted_generation_resumes_and_one_of_other_settings_is_refused(tmp_path, capsys):
    root = generate_dataset(tmp_path / "d", **TINY, workers=0, progress=False)
    before = _files(root)
    (root / "manifest.json").unlink()  # as a run cut short before its manifest leaves it
    layout.write_manifest(root, json.loads(before["manifest.json"]), layout.GENERATING)
    assert cli("--out", str(root), "--samples", "6", "--seed", "3") == 2
    assert f"{root} holds an unfinished generation of other settings: seed 0" in capsys.readouterr().err
    generate_dataset(root, **TINY, workers=0, progress=False)
    assert _files(root) == before


def test_case_10_a_resumed_generation_regenerates_samples_whose_files_were_damaged(tmp_path, capsys):
    root = generate_dataset(tmp_path / "d", **TINY, workers=0, progress=False)
    before = _files(root)
    voxels = root / "samples" / "000002" / "voxels.npy"
    voxels.write_bytes(voxels.read_bytes()[:100])  # truncated
    png = root / "samples" / "000004" / "left.png"
    data = bytearray(png.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte changed: the file still has its length and its end
    png.write_bytes(bytes(data))
    generate_dataset(root, **TINY, workers=0, progress=True)
    assert "generated 2 samples" in capsys.readouterr().err
    assert _files(root) == before


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads the process table in /proc")
def test_case_13b_workers_stop_soon_after_their_parent_is_killed(tmp_path):
    root = tmp_path / "d"
    # About 0.2 s a sample here: the tasks queued to the workers would keep them going for seconds.
    script = (f"from recon.core.data import generate_dataset; generate_dataset({str(root)!r}, samples=40, "
              "resolution=32, image_size=128, workers=2, progress=False)")
    parent = subprocess.Popen([sys.executable, "-c", script], env=os.environ.copy())
    try:
        deadline = time.monotonic() + 120
        while not any((root / "samples").glob("0*")) and time.monotonic() < deadline:  # a task done: both busy
            time.sleep(0.05)
        workers = _children(parent.pid)
        assert workers and parent.poll() is None
        parent.kill()
        parent.wait()
        killed = time.monotonic()
        while any(map(_alive, workers)) and time.monotonic() - killed < 10:
            time.sleep(0.05)
        assert time.monotonic() - killed < 1.5, "workers ran on after their parent was killed"
    finally:
        parent.kill()
        for pid in _children(parent.pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl's parent-death signal is Linux's")
def test_case_13c_a_worker_asks_linux_to_kill_it_with_its_parent():
    # What makes 13b's bound hold on a loaded machine: the kernel's SIGKILL, not the worker's poll.
    script = ("import ctypes, os; from recon.core.data.generator import _worker_init; _worker_init(os.getppid()); "
              "sig = ctypes.c_int(); ctypes.CDLL(None).prctl(2, ctypes.byref(sig), 0, 0, 0); print(sig.value)")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(int(signal.SIGKILL))


def _stat(pid: int) -> list[str]:
    text = Path(f"/proc/{pid}/stat").read_text()
    return text[text.rindex(")") + 2:].split()  # state, parent, ...


def _children(parent: int) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and int(_stat(int(entry.name))[1]) == parent:
                pids.append(int(entry.name))
        except (OSError, ValueError):
            continue
    return pids


def _alive(pid: int) -> bool:
    try:
        return _stat(pid)[0] != "Z"
    except OSError:
        return False
