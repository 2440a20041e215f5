"""A dataset of the user's meshes (`recon data generate --meshes`), made from meshes written here with
trimesh's own creation functions: voxels against the analytic solids, masks against the voxels
through every camera, the fallback for an open mesh, skipped files, bytes, resume, training and
evaluating on meshes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from recon.core import build_model, load_pipeline
from recon.core.cli import main
from recon.core.contracts.cameras import r2n2_camera
from recon.core.contracts.errors import DataError
from recon.core.contracts.geometry import voxel_centres
from recon.core.data import check_dataset, layout, raycast
from recon.core.data.mesh_dataset import generate_mesh_dataset
from recon.core.data.mesh_voxels import mesh_winding
from recon.core.data.pose import Pose, random_pose
from recon.core.data.raycast import column_crossings, first_hits
from recon.core.data.render import background, random_appearance, render_camera, render_mesh
from recon.core.data.shapes import random_shape
from recon.core.run.checkpoint import save_checkpoint

from support import TINY, TINY_HULL, make_checkpoint

SMALL = dict(resolution=32, image_size=32, points=256, workers=0, progress=False)


def _open_box() -> trimesh.Trimesh:
    box = trimesh.creation.box((0.9, 0.7, 0.6))
    keep = box.face_normals[:, 2] < 0.5  # no top
    return trimesh.Trimesh(box.vertices, box.faces[keep])


# Each mesh of the folder: its file, the mesh, and its solid in its own frame (None: open, no solid).
def _analytic_box(half):
    return lambda p: (np.abs(p) <= half).all(-1)


def _annulus(p, inner=0.25, outer=0.5, half=0.15):
    rho = np.linalg.norm(p[..., :2], axis=-1)
    return (rho >= inner) & (rho <= outer) & (np.abs(p[..., 2]) <= half)


MESHES = {
    "boxes/box.obj": (lambda: trimesh.creation.box((0.5, 0.8, 0.3)), _analytic_box(np.array([0.25, 0.4, 0.15]))),
    "boxes/slab.off": (lambda: trimesh.creation.box((1.0, 0.6, 0.2)), _analytic_box(np.array([0.5, 0.3, 0.1]))),
    "round/icosphere.stl": (lambda: trimesh.creation.icosphere(subdivisions=3, radius=1.0),
                            lambda p: np.linalg.norm(p, axis=-1) <= 1.0),
    "round/cylinder.ply": (lambda: trimesh.creation.cylinder(radius=0.4, height=1.0, sections=64),
                           lambda p: (np.linalg.norm(p[..., :2], axis=-1) <= 0.4) & (np.abs(p[..., 2]) <= 0.5)),
    "round/annulus.glb": (lambda: trimesh.creation.annulus(0.25, 0.5, 0.3, sections=64), _annulus),
    "open/open_box.obj": (_open_box, None),
}
USABLE = sorted(MESHES)
UNREADABLE = {"broken/corrupt.stl": bytes(range(256)) * 3, "broken/words.obj": b"a text file, not a mesh\n"}


def write_meshes(folder: Path) -> Path:
    for name, (make, _) in MESHES.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        make().export(folder / name)
    for name, data in UNREADABLE.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    return folder


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> Path:
    return write_meshes(tmp_path_factory.mktemp("meshes"))


@pytest.fixture(scope="module")
def posed(tmp_path_factory, meshes) -> Path:
    return generate_mesh_dataset(tmp_path_factory.mktemp("posed") / "d", meshes, pose="any", **SMALL)


def _iou(a, b) -> float:
    return float(np.logical_and(a, b).sum() / max(np.logical_or(a, b).sum(), 1))


def _in_source_frame(meta: dict, points: np.ndarray) -> np.ndarray:
    """World points in the frame of the mesh file, by the placement its meta.json records."""
    pose = Pose(np.array(meta["rotation"]), meta["scale"], np.array(meta["translation"]))
    return pose.to_local(points) * meta["frame"]["side"] + np.array(meta["frame"]["centre"])


def _samples(root: Path) -> dict[str, dict]:
    metas = [layout.read_meta(root, sid) for sid in layout.sample_ids(root)]
    return {meta["source"]["file"]: meta for meta in metas}


def test_voxels_agree_with_the_analytic_solids(posed):
    samples = _samples(posed)
    assert sorted(samples) == USABLE
    for name, (_, solid) in MESHES.items():
        meta = samples[name]
        voxels = layout.read_voxels(posed, meta["id"], 32)
        if solid is None:
            continue
        truth = solid(_in_source_frame(meta, voxel_centres(32)))
        assert meta["voxels"] == "winding" and truth.sum() > 500, name
        assert _iou(voxels, truth) >= (0.999 if name.startswith("boxes") else 0.97), name  # a box is its mesh
        points = _in_source_frame(meta, layout.read_points(posed, meta["id"]).astype(np.float64))
        assert points.shape == (256, 3)
        near = ~solid(points * 1.02) | ~solid(points * 0.98)  # on the surface: just outside or just inside it
        assert near.all(), name


RIGS = [{"type": "orthographic5"}, {"type": "r2n2", "views": 6}, {"type": "sphere", "views": 4}]


@pytest.mark.parametrize("rig", RIGS)
def test_masks_agree_with_the_voxels_through_every_camera(tmp_path, meshes, rig):
    views = {} if rig["type"] == "orthographic5" else {"views": [f"{rig['type']}_{i:02d}" for i in range(rig["views"])]}
    root = generate_mesh_dataset(tmp_path / "d", meshes, rig=rig, **views, **{**SMALL, "image_size": 48})
    assert check_dataset(root) == []  # it projects the voxels through each view's camera
    meta = layout.read_meta(root, "000000")
    assert ("cameras" in meta) == (rig["type"] != "orthographic5")
    masks = [layout.read_png(root, "000000", layout.mask_file(v), False) for v in meta["settings"]["views"]]
    assert all(0 < (m > 0).mean() < 0.9 for m in masks)  # the object is seen, and not the whole image


def test_the_mesh_renderer_draws_what_the_shape_renderer_draws():
    """A cube as a mesh and as the synthetic generator's shape, posed, lit and framed alike."""
    rng = np.random.default_rng(4)
    cube = random_shape("cube", rng)
    mesh = trimesh.creation.box((1.0, 1.0, 1.0))
    pose = random_pose(rng, "any", mesh.vertices)
    look = random_appearance(rng)
    camera = r2n2_camera(30.0, 27.0, 1.5, 64)
    triangles = pose.to_world(mesh.vertices)[mesh.faces]
    ground = background(look.background, 64, np.random.default_rng(5))
    want_image, want_mask = render_camera(cube, pose, look, camera, ground)
    for closed in (True, False):  # the faces turned away culled, or not
        image, mask = render_mesh(triangles, closed, pose, look, camera, ground)
        assert (mask != want_mask).mean() < 0.002 and mask.any()
        differ = np.abs(image.astype(int) - want_image).max(-1)
        assert np.mean(differ <= 2) > 0.99


def test_winding_is_exact_where_a_column_runs_through_vertices_and_edges():
    # At 15^3 a column of centres runs through x = y = 0, the icosphere's poles, where a fan of faces meets.
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.45)
    grid = mesh_winding(sphere.vertices[sphere.faces], 15)
    centres = voxel_centres(15)
    assert (grid[7, 7] == (np.abs(centres[7, 7, :, 2]) <= 0.45)).all()
    assert _iou(grid, np.linalg.norm(centres, axis=-1) <= 0.43) > 0.9
    # A box whose corners stand on columns and whose faces hold centres: each centre on a face is
    # counted once, as a centre moved off it by an infinitesimal step along +x, +y.
    c = (np.arange(16) + 0.5) / 16 - 0.5
    box = trimesh.creation.box(bounds=[[c[3], c[4], -0.3], [c[10], c[12], 0.3]])
    grid = mesh_winding(box.vertices[box.faces], 16)
    assert grid.sum() == grid[3:10, 4:12].sum() == 7 * 8 * 10


def test_the_rays_are_cast_alike_however_many_pairs_are_tested_at_once(monkeypatch):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    triangles = sphere.vertices[sphere.faces]
    camera = r2n2_camera(10.0, 25.0, 1.4, 48)
    whole = first_hits(camera, triangles), column_crossings(triangles, 16)
    monkeypatch.setattr(raycast, "PAIRS_AT_ONCE", 997)  # hundreds of chunks, boxes split across them
    parts = first_hits(camera, triangles), column_crossings(triangles, 16)
    for a, b in zip(whole, parts):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)
    assert (whole[0][0] >= 0).sum() > 300


def test_an_open_mesh_is_voxelized_as_its_shell_and_counted(posed):
    manifest = json.loads((posed / layout.MANIFEST).read_text())
    meta = _samples(posed)["open/open_box.obj"]
    assert manifest["fallback"] == [meta["id"]] and meta["voxels"] == "shell"
    assert {s["voxels"] for s in _samples(posed).values()} == {"winding", "shell"}
    voxels = layout.read_voxels(posed, meta["id"], 32)
    local, half = _in_source_frame(meta, voxel_centres(32)), np.array([0.45, 0.35, 0.3])
    voxel = meta["frame"]["side"] / (meta["scale"] * 32)  # a voxel's side in the file's units
    inside = (np.abs(local) <= half - voxel).all(-1)  # a voxel's centre more than a voxel inside the box
    assert voxels.sum() > 300 and not (voxels & inside).any()  # its walls, not a solid: it does not close
    assert (voxels <= (np.abs(local) <= half + voxel).all(-1)).all()  # and no voxel beyond them


def test_files_that_are_no_mesh_are_skipped_with_their_names_and_counted(tmp_path, meshes, capsys):
    out = tmp_path / "d"
    assert main(["data", "generate", "--meshes", str(meshes), "--out", str(out), "--resolution", "16",
                 "--image-size", "16", "--points", "16", "--workers", "0"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert ("skipped broken/corrupt.stl: not a STL file that trimesh reads (neither the binary form nor UTF-8 "
            "text)") in err
    assert "skipped broken/words.obj: holds no faces" in err
    assert "6 meshes, 1 of them open or broken (voxelized as their shell, filled where it closes); 2 file(s) " \
           "skipped" in err
    manifest = json.loads((out / layout.MANIFEST).read_text())
    assert sorted(manifest["skipped"]) == sorted(UNREADABLE)
    assert [s["file"] for s in manifest["sources"].values()] == USABLE
    assert manifest["sources"]["000000"]["sha256"] == layout.checksum(meshes / USABLE[0])


def test_a_folder_with_no_mesh_is_refused(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["data", "generate", "--meshes", str(empty), "--out", str(tmp_path / "d")]) == 2
    assert f"{empty} is empty; expected mesh files" in capsys.readouterr().err
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "words.obj").write_text("no mesh here\n")
    (broken / "notes.txt").write_text("not even a mesh's name\n")
    assert main(["data", "generate", "--meshes", str(broken), "--out", str(tmp_path / "d")]) == 2
    assert (f"none of the 1 mesh files under {broken.resolve()} holds a mesh recon can use: words.obj: holds no faces"
            in " ".join(capsys.readouterr().err.split()))
    assert not (tmp_path / "d").exists()


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_one_seed_gives_the_same_bytes_serial_or_parallel(tmp_path, meshes):
    tiny = dict(resolution=16, image_size=16, points=32, progress=False)
    a = _files(generate_mesh_dataset(tmp_path / "a", meshes, workers=0, **tiny))
    b = _files(generate_mesh_dataset(tmp_path / "b", meshes, workers=2, **tiny))
    assert a == b and len(a) == 6 * 13 + 1
    c = _files(generate_mesh_dataset(tmp_path / "c", meshes, workers=0, seed=1, **tiny))
    assert c["samples/000000/voxels.npy"] != a["samples/000000/voxels.npy"]


def test_the_split_is_by_mesh_and_stratified_by_kind(tmp_path):
    folder = tmp_path / "m"
    for kind, make in (("blocks", lambda i: trimesh.creation.box((1, 1 + i / 10, 1))),
                       ("balls", lambda i: trimesh.creation.icosphere(1, radius=1 + i / 10))):
        (folder / kind).mkdir(parents=True)
        for i in range(10):
            make(i).export(folder / kind / f"{i}.stl")
    root = generate_mesh_dataset(tmp_path / "d", folder, resolution=16, image_size=16, points=8, workers=0,
                                 progress=False, split={"train": 0.6, "val": 0.2, "test": 0.2})
    manifest = json.loads((root / layout.MANIFEST).read_text())
    split = manifest["split"]
    assert sorted(split["train"] + split["val"] + split["test"]) == layout.sample_ids(root)
    assert manifest["counts"] == {"balls": 10, "blocks": 10}
    for name, share in (("train", 6), ("val", 2), ("test", 2)):
        kinds = [manifest["sources"][sid]["kind"] for sid in split[name]]
        assert kinds.count("balls") == kinds.count("blocks") == share, name


def test_a_rerun_resumes_and_a_changed_mesh_is_remade_only_with_overwrite(tmp_path, meshes, capsys):
    folder = shutil.copytree(meshes, tmp_path / "m")
    tiny = dict(resolution=16, image_size=16, points=32, workers=0)
    root = generate_mesh_dataset(tmp_path / "d", folder, progress=False, **tiny)
    before = _files(root)
    (root / "samples" / "000002" / "voxels.npy").unlink()
    generate_mesh_dataset(root, folder, progress=True, **tiny)
    assert "generated 1 samples" in capsys.readouterr().err and _files(root) == before
    stamps = {sid: (root / "samples" / sid / "meta.json").stat().st_mtime_ns for sid in layout.sample_ids(root)}
    trimesh.creation.box((0.2, 0.9, 0.9)).export(folder / "boxes/box.obj")  # another mesh under the same name
    changed = layout.sample_id(USABLE.index("boxes/box.obj"))
    with pytest.raises(DataError, match=rf"holds a dataset of other settings: sources.{changed} .*, where you asked "
                                        rf"for sources.{changed} .*To replace it, add --overwrite"):
        generate_mesh_dataset(root, folder, progress=False, **tiny)
    generate_mesh_dataset(root, folder, progress=False, overwrite=True, **tiny)
    remade = [sid for sid in layout.sample_ids(root) if (root / "samples" / sid / "meta.json").stat().st_mtime_ns
              != stamps[sid]]
    assert remade == [changed]
    assert layout.read_meta(root, changed)["source"]["sha256"] == layout.checksum(folder / "boxes/box.obj")


def test_a_scene_of_several_meshes_is_one_sample(tmp_path):
    folder = tmp_path / "m" / "pairs"
    folder.mkdir(parents=True)
    scene = trimesh.Scene([trimesh.creation.box((1, 1, 1)), trimesh.creation.box((1, 1, 1))])
    scene.graph.update(scene.graph.nodes_geometry[1], matrix=trimesh.transformations.translation_matrix([2, 0, 0]))
    scene.export(folder / "two.glb")
    root = generate_mesh_dataset(tmp_path / "d", tmp_path / "m", resolution=32, image_size=32, points=16,
                                 workers=0, progress=False, pose="none")
    meta = layout.read_meta(root, "000000")
    assert meta["faces"] == 24 and meta["frame"]["side"] == pytest.approx(3.0)
    voxels = layout.read_voxels(root, "000000", 32)
    assert ndimage_parts(voxels) == 2  # the two cubes, placed apart as the scene places them


def ndimage_parts(voxels) -> int:
    from scipy import ndimage

    return ndimage.label(voxels)[1]


def test_a_pipeline_trains_on_a_mesh_dataset_and_a_sample_shows(tmp_path, meshes, capsys):
    data = generate_mesh_dataset(tmp_path / "d", meshes, resolution=16, image_size=32, points=64, workers=0,
                                 progress=False, split={"train": 0.5, "val": 0.25, "test": 0.25})
    sets = [arg for item in TINY + ["train.epochs=1"] for arg in ("--set", item)]
    assert main(["run", "--pipeline", "enhanced_pix2vox_cpu", "--data", str(data), "--out", str(tmp_path / "run"),
                 "--quiet", *sets]) == 0
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["samples"] == 2 and set(report["per_kind"]) <= {"boxes", "round", "open"}
    assert main(["data", "show", str(data), "0", "--out", str(tmp_path / "page.html")]) == 0
    assert "boxes/box.obj" in (tmp_path / "page.html").read_text()


def test_evaluate_a_checkpoint_on_a_folder_of_meshes(tmp_path, meshes, capsys):
    spec = load_pipeline("visual_hull", TINY_HULL)
    checkpoint = save_checkpoint(tmp_path / "hull.pt", spec=spec, model=build_model(spec))
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--meshes", str(meshes), "--data",
                 str(tmp_path / "rendered"), "--out", str(tmp_path / "ev")]) == 0
    report = json.loads((tmp_path / "ev" / f"report-meshes-{meshes.name}.json").read_text())
    assert report["samples"] == 6 and sorted(report["per_kind"]) == ["boxes", "open", "round"]
    assert report["meshes"] == str(meshes) and report["dataset"] == str(tmp_path / "rendered")
    # The hull of the true silhouettes holds the solid, but for the masks' resampling to 16^3 and the open
    # box's shell (half a voxel wider than its views): the masks and the voxels agree.
    assert report["metrics"]["recall_occupied"] > 0.93 and report["metrics"]["iou"] > 0.5
    assert (tmp_path / "ev" / f"report-meshes-{meshes.name}.html").is_file()


def test_a_checkpoint_with_no_threshold_chosen_on_val_is_refused_on_meshes(tmp_path, meshes, capsys):
    checkpoint = make_checkpoint(tmp_path / "untrained.pt")  # eval.threshold val, none stored
    assert main(["evaluate", "--checkpoint", str(checkpoint), "--meshes", str(meshes), "--data",
                 str(tmp_path / "rendered"), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "the checkpoint holds no threshold chosen on val" in err and "has no val split to choose one on" in err
