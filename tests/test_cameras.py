"""Cameras as data, and images and grids related through any of them (recon.core.contracts.cameras
and .lifting): the five conventions views are five cameras with today's geometry exactly, a
pinhole camera lands where hand computation says, and lifting through perspective cameras is the
brute-force visual hull; and docs/cameras.md's recipes (a turntable, COLMAP) write the cameras they describe."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from recon.core import (
    CAMERA_DIM,
    BuildContext,
    Camera,
    DataError,
    FeatureSpec,
    build_stage,
    cameras_tensor,
    interval_through,
    lift_through,
    march,
    pinhole,
    table_cameras,
    table_view,
    view_camera,
    visual_hull_through,
)
from recon.core.contracts.cameras import project, turned_cameras
from recon.core.contracts.geometry import (
    UPRIGHT_TURNS,
    VIEW_NAMES,
    interval_volume,
    lift,
    project_mask,
    ray_intervals,
    visual_hull,
    voxel_centres,
    world_to_image,
)
from recon.core.contracts.lifting import voxel_projections

from support import solid_ball

R = 16


@pytest.fixture
def grid():
    return np.random.default_rng(3).random((R, R, R)) > 0.6


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_the_five_views_are_cameras_with_the_tables_geometry(grid, view):
    camera = view_camera(view, R)
    assert camera.orthographic and table_view(cameras_tensor([camera])) == view
    points = voxel_centres(R).reshape(-1, 3)
    uv, depth = camera.project(points)
    u, v, d = world_to_image(points, view)  # [-1, 1] over the cube's extent
    np.testing.assert_allclose(uv, np.stack([(u + 1) / 2 * R - 0.5, (v + 1) / 2 * R - 0.5], axis=-1), atol=1e-9)
    np.testing.assert_allclose(depth, (d + 1) / 2, atol=1e-9)  # 0 at the camera's face of the cube
    # The silhouette through the camera is the table's mask, pixel for pixel.
    cols, rows = np.rint(uv[grid.reshape(-1)]).astype(int).T
    seen = np.zeros((R, R), bool)
    seen[rows, cols] = True
    assert np.array_equal(seen, project_mask(grid, view))


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_the_general_path_gives_the_axis_aligned_one_on_the_five_views(grid, view):
    cameras = table_cameras([view], 32, 2)[:, 0]
    maps = torch.randn(2, 3, 8, 8)
    projections, depth = voxel_projections(cameras, R)
    general = F.grid_sample(maps, projections, mode="bilinear", padding_mode="border", align_corners=False)
    torch.testing.assert_close(general.unflatten(-1, (R, R)), lift(maps, view, R), atol=1e-6, rtol=0)
    volume = torch.from_numpy(grid)[None].expand(2, -1, -1, -1)
    for got, want in zip(march(volume, cameras, R, R), ray_intervals(volume, view)):
        torch.testing.assert_close(got.float(), want.float(), atol=1e-6, rtol=0)
    hit, near, far = (torch.rand(2, R, R), torch.rand(2, R, R) * 0.5, 0.5 + torch.rand(2, R, R) * 0.5)
    # A camera a hair off the table's takes the general path, and gives the same soft interval
    # (to what a thousandth of a pixel moves at the interval's slope of 64 a grid side).
    nudged = cameras.clone()
    nudged[:, 2] += 1e-3  # a thousandth of a pixel
    assert table_view(nudged) is None
    torch.testing.assert_close(interval_through(hit, near, far, nudged, R, 4.0),
                               interval_volume(hit, near, far, view, 4.0), atol=1e-2, rtol=0)
    torch.testing.assert_close(lift_through(maps, nudged, R), lift(maps, view, R), atol=1e-2, rtol=0)


def test_a_pinhole_camera_projects_known_points_to_hand_computed_pixels():
    # At (0, -2, 0) looking at the origin, up +z: columns along +x, rows down along -z, depth along +y.
    camera = pinhole([0.0, -2.0, 0.0], focal=100.0, size=64)
    np.testing.assert_allclose(camera.R, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.25], [-0.2, -0.5, -0.3]])
    uv, depth = camera.project(points)
    # x_c = x, y_c = -z, z_c = y + 2; u = 100 x_c / z_c + 31.5, v = 100 y_c / z_c + 31.5
    expected = [[31.5, 31.5], [31.5 + 25.0, 31.5], [31.5, 31.5 - 100 * 0.25 / 2.5], [31.5 - 100 * 0.2 / 1.5,
                                                                                   31.5 + 100 * 0.3 / 1.5]]
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    np.testing.assert_allclose(depth, [2.0, 2.0, 2.5, 1.5], atol=1e-12)
    got, z = project(cameras_tensor([camera]), torch.from_numpy(points).float())  # the batch's way
    np.testing.assert_allclose(got[0].numpy(), expected, atol=1e-4)
    np.testing.assert_allclose(z[0].numpy(), [2.0, 2.0, 2.5, 1.5], atol=1e-5)


def test_a_camera_survives_json_the_batch_vector_a_crop_and_a_resize():
    camera = pinhole([1.1, -0.9, 0.8], focal=120.0, size=137)
    again = Camera.from_json(camera.to_json())
    back = Camera.from_vector(camera.vector())
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3))
    for other in (again, back):
        np.testing.assert_allclose(other.project(points)[0], camera.project(points)[0], atol=1e-3)
    # A crop moves the principal point; a resize scales about the pixel centres' grid.
    small = camera.cropped(4, 4, 128, 128).resized(64, 64)
    np.testing.assert_allclose(small.project(points)[0], (camera.project(points)[0] - 4 + 0.5) / 2 - 0.5, atol=1e-9)
    assert camera.vector().shape == (CAMERA_DIM,)


@pytest.mark.parametrize("change, message", [
    (lambda c: {**c, "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "R must be a rotation"),
    (lambda c: {**c, "R": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "R must be a rotation"),
    (lambda c: {**c, "t": [0, float("nan"), 0]}, "must be finite"),
    (lambda c: {**c, "t": [0, 0, -5.0]}, "entirely outside"),  # the cube behind the camera
    (lambda c: {**c, "K": [[100, 0, 5000], [0, 100, 31.5], [0, 0, 1]]}, "entirely outside"),
    (lambda c: {**c, "K": [[-1, 0, 31.5], [0, 100, 31.5], [0, 0, 1]]}, "K must be"),
    (lambda c: {**c, "model": "fisheye"}, "model must be pinhole or orthographic"),
    (lambda c: {**c, "width": 0}, "width must be a whole number"),
    (lambda c: {k: v for k, v in c.items() if k != "t"}, "missing t"),
    (lambda c: {**c, "skew": 0}, "unknown key"),
])
def test_bad_cameras_are_refused_naming_the_view(change, message):
    good = pinhole([0.0, -2.0, 0.0], focal=100.0, size=64).to_json()
    with pytest.raises(DataError, match=f"cameras.left: .*{message}"):
        Camera.from_json(change(good), "cameras.left")


def random_cameras(n: int, size: int, seed: int = 0) -> list[Camera]:
    rng = np.random.default_rng(seed)
    cameras = []
    for _ in range(n):
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(0.1, 0.9)
        d = rng.uniform(1.4, 2.2)
        centre = d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        cameras.append(pinhole(centre, focal=rng.uniform(0.9, 1.3) * size, size=size))
    return cameras


def brute_force_hull(masks: np.ndarray, cameras: list[Camera], resolution: int) -> np.ndarray:
    """Every voxel centre projected into every mask, read at the pixel it falls in."""
    points = voxel_centres(resolution).reshape(-1, 3)
    inside = np.ones(len(points), bool)
    for mask, camera in zip(masks, cameras):
        uv, _ = camera.project(points)
        col = np.clip(np.floor(uv[:, 0] + 0.5).astype(int), 0, camera.width - 1)
        row = np.clip(np.floor(uv[:, 1] + 0.5).astype(int), 0, camera.height - 1)
        inside &= mask[row, col]
    return inside.reshape((resolution,) * 3)


def silhouettes(voxels: np.ndarray, cameras: list[Camera]) -> np.ndarray:
    volume = torch.from_numpy(voxels)[None]
    return np.stack([march(volume, cameras_tensor([c]), c.height, c.width)[0][0].numpy() for c in cameras])


def test_lifting_the_true_masks_of_a_perspective_sample_is_the_brute_force_visual_hull():
    ball = solid_ball(24)
    cameras = random_cameras(5, 48)
    masks = silhouettes(ball, cameras)
    hull = visual_hull_through(torch.from_numpy(masks)[None], cameras_tensor(cameras)[None], 20)[0].numpy()
    expected = brute_force_hull(masks, cameras, 20)
    # grid_sample's nearest pixel and floor(u + 0.5) part only at exact half-pixel ties
    assert (hull != expected).mean() < 1e-3 and hull.sum() > 0
    # and the hull holds the object, but for voxels at its edge whose pixel's ray passes them by
    assert (brute_force_hull(masks, cameras, 24) & ball).sum() / ball.sum() > 0.95


@pytest.mark.parametrize("views", [1, 3, 24])
def test_lift_serves_any_cameras_and_number_of_views_in_any_order(views):
    cameras = cameras_tensor(random_cameras(views, 32, seed=views))[None].expand(2, -1, -1)
    names = tuple(f"r2n2_{i:02d}" for i in range(views))
    ctx = BuildContext(names, 32, 16, FeatureSpec("spatial", 6, (16, 16)))
    params = {"resolution": 8, "fusion": ["min", "max", "mean", "variance"], "intervals": True}
    fuser = build_stage("fuser", {"type": "lift", "params": params}, ctx)
    features = torch.randn(2, views, 6, 16, 16)
    out = fuser(features, names, cameras=cameras)
    assert out.fused.shape == (2, fuser.out_spec.channels, 8, 8, 8)
    order = torch.randperm(views)
    turned = fuser(features[:, order], tuple(names[i] for i in order.tolist()), cameras=cameras[:, order])
    torch.testing.assert_close(turned.fused, out.fused, atol=1e-5, rtol=1e-5)
    losses = fuser.auxiliary_losses(out.aux, (torch.rand(2, 16, 16, 16) > 0.7).float())
    assert all(torch.isfinite(v) for v in losses.values())


def test_the_variance_of_the_views_is_their_pairs_mean_in_one_channel():
    ctx = BuildContext(VIEW_NAMES, 32, 16, FeatureSpec("spatial", 4, (8, 8)))
    features = torch.randn(1, 5, 4, 8, 8)
    variance = build_stage("fuser", {"type": "lift", "params": {"resolution": 8, "fusion": ["variance"]}}, ctx)
    pairs = build_stage("fuser", {"type": "lift", "params": {"resolution": 8, "fusion": ["pairs"]}}, ctx)
    v = variance(features, VIEW_NAMES).fused
    p = pairs(features, VIEW_NAMES).fused.mean(dim=1, keepdim=True)
    torch.testing.assert_close(p, v * 2 * 5 / 4, atol=1e-5, rtol=1e-4)
    assert variance.any_views and not pairs.any_views


def test_views_without_a_table_camera_need_the_batchs_cameras():
    ctx = BuildContext(("r2n2_00",), 32, 16, FeatureSpec("spatial", 4, (8, 8)))
    fuser = build_stage("fuser", {"type": "lift", "params": {"resolution": 8}}, ctx)
    with pytest.raises(Exception, match="r2n2_00 have no camera in the conventions' table"):
        fuser(torch.randn(1, 1, 4, 8, 8), ("r2n2_00",))
    with pytest.raises(Exception, match=r"cameras must be \[B, V, 19\]"):
        fuser(torch.randn(1, 1, 4, 8, 8), ("r2n2_00",), cameras=torch.zeros(1, 2, CAMERA_DIM))


def test_the_conventions_hull_through_cameras_is_the_tables():
    grid = solid_ball(R)
    masks = torch.from_numpy(np.stack([project_mask(grid, v) for v in VIEW_NAMES]))[None]
    hull = visual_hull_through(masks, table_cameras(VIEW_NAMES, R, 1), R)[0].numpy()
    assert np.array_equal(hull, visual_hull({v: project_mask(grid, v) for v in VIEW_NAMES}, R))


# Turns of the cube through cameras (eval.symmetries on any views) ----------------------------


@pytest.mark.parametrize("turn", UPRIGHT_TURNS, ids=lambda t: f"{t.axes}{t.signs}")
def test_a_turned_camera_sees_the_turned_point_where_the_camera_saw_the_point(turn):
    cameras = random_cameras(3, 40, seed=5) + [view_camera("left", 40)]
    cameras[1] = Camera("pinhole", np.array([[50.0, 0, 12.0], [0, 55.0, 21.0], [0, 0, 1]]), cameras[1].R,
                        cameras[1].t, 40, 30)  # off-centre principal point, not square
    batch = cameras_tensor(cameras)[None]
    points = torch.rand(50, 3) - 0.5
    q = torch.as_tensor(turn.matrix, dtype=torch.float32)
    turned = turned_cameras(batch, turn)
    for i in range(len(cameras)):
        uv, z = project(batch[:, i], points)
        turned_uv, turned_z = project(turned[:, i], points @ q.T)
        if turn.mirrors:  # the image flipped left to right: column u is column W - 1 - u
            uv = torch.stack([cameras[i].width - 1 - uv[..., 0], uv[..., 1]], dim=-1)
        torch.testing.assert_close(turned_uv, uv, atol=1e-3, rtol=0)
        torch.testing.assert_close(turned_z, z, atol=1e-5, rtol=0)
        rotation = Camera.from_vector(turned[0, i].numpy()).R
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-5)  # a camera's, mirror or not


def test_the_turns_of_a_perspective_hull_average_to_the_hull_itself():
    # The hull commutes with every turn, so the average over the turns is the hull; cameras turned
    # the wrong way, an image not flipped with its mirrored camera or a grid turned back wrong would not be.
    from types import SimpleNamespace

    from recon.core.run.predict import turned_probabilities

    ball = solid_ball(24)
    ball[:12, :6] = False  # no symmetry of its own under the turns
    cameras = random_cameras(4, 40, seed=2)
    masks = torch.from_numpy(silhouettes(ball, cameras))[None].float()
    batch = {"images": torch.rand(1, 4, 3, 40, 40), "masks": masks, "cameras": cameras_tensor(cameras)[None],
             "views": tuple(f"r2n2_{i:02d}" for i in range(4))}

    def hull(b):
        return SimpleNamespace(logits=visual_hull_through(b["masks"] > 0.5, b["cameras"], 12).float() * 20 - 10)

    probs, _ = turned_probabilities(hull, batch)
    plain = torch.sigmoid(hull(batch).logits)
    assert (plain > 0.5).any() and (plain < 0.5).any()
    assert ((probs > 0.5) != (plain > 0.5)).float().mean() < 2e-3  # nearest-pixel ties at exact half pixels


# A user's photos and their cameras ------------------------------------------------------------

LIFT_TINY = ["data.image_size=32", "data.resolution=16", "data.num_workers=0",
             "model.encoder.params={channels: [4, 8], stride: 2, out_channels: 6, image: true, context: true}",
             "model.fuser.params.resolution=8", "model.decoder.params={resolution: 16, channels: [4, 8], depth: 1}"]


@pytest.fixture(scope="module")
def lift_checkpoint(tmp_path_factory):
    from recon.core import build_model, load_pipeline
    from recon.core.run.checkpoint import save_checkpoint

    torch.manual_seed(0)
    spec = load_pipeline("recon_lift_r2n2_cpu", LIFT_TINY)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "lift.pt", spec=spec, model=build_model(spec))


def photos(tmp_path, n: int, size=(40, 30)):
    import cv2

    rng = np.random.default_rng(0)
    files = []
    for i in range(n):
        path = tmp_path / f"photo{i}.png"
        cv2.imwrite(str(path), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
        files.append(path)
    return files


def test_reconstruct_takes_any_views_through_their_cameras(lift_checkpoint, tmp_path):
    from recon.core import ReconstructionPipeline

    files = photos(tmp_path, 3)
    cameras = [pinhole(c.centre, 30.0, 40).to_json() for c in random_cameras(3, 40, seed=1)]
    for c in cameras:
        c["height"], c["K"][1][2] = 30, 14.5  # the 40x30 photos
    pipe = ReconstructionPipeline.from_checkpoint(lift_checkpoint)
    rec = pipe.reconstruct({f.name: f for f in files}, cameras={f.name: c for f, c in zip(files, cameras)})
    assert rec.occupancy.shape == (16, 16, 16) and rec.views == ("view_00", "view_01", "view_02")
    assert [Path(rec.images[v].where).name for v in rec.views] == ["photo0.png", "photo1.png", "photo2.png"]
    # The same photos in another order, with their cameras, give the same grid: the fuser reads cameras, not slots.
    again = pipe.reconstruct([files[2], files[0], files[1]], cameras=[cameras[2], cameras[0], cameras[1]])
    np.testing.assert_allclose(again.probabilities, rec.probabilities, atol=1e-5)
    with pytest.raises(DataError, match="give one camera per view"):
        pipe.reconstruct(files[:2], cameras=cameras)
    with pytest.raises(DataError, match="view 'photo0.png': its camera: R must be a rotation"):
        stretched = {**cameras[0], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}
        pipe.reconstruct({files[0].name: files[0]}, cameras={files[0].name: stretched})


def test_recon_reconstruct_reads_a_cameras_file(lift_checkpoint, tmp_path, capsys):
    import json

    from recon.core.cli import main

    files = photos(tmp_path, 2, size=(32, 32))
    cameras = {f.stem: c.to_json() for f, c in zip(files, random_cameras(2, 32, seed=2))}
    (tmp_path / "cameras.json").write_text(json.dumps(cameras))
    out = tmp_path / "out"
    assert main(["reconstruct", "--checkpoint", str(lift_checkpoint), "--views", *map(str, files),
                 "--cameras", str(tmp_path / "cameras.json"), "--out", str(out), "--format", "npy"]) == 0
    assert np.load(out / "voxels.npy").shape == (16, 16, 16)
    printed = capsys.readouterr().out
    assert re.search(r"view_00 <- \S*photo0.png", printed) and re.search(r"view_01 <- \S*photo1.png", printed)
    (tmp_path / "cameras.json").write_text(json.dumps({"photo0": cameras["photo0"]}))
    assert main(["reconstruct", "--checkpoint", str(lift_checkpoint), "--views", *map(str, files),
                 "--cameras", str(tmp_path / "cameras.json"), "--out", str(out)]) == 2
    assert "has no camera for photo1.png" in capsys.readouterr().err
    for text, message in (("{", "is not valid JSON"),
                          ("[1, 2]", "holds a list; expected an object mapping each image's file name to its camera"),
                          (None, "does not exist")):
        path = tmp_path / "bad.json"
        path.unlink(missing_ok=True)
        if text is not None:
            path.write_text(text)
        assert main(["reconstruct", "--checkpoint", str(lift_checkpoint), "--views", *map(str, files),
                     "--cameras", str(path), "--out", str(out)]) == 2
        assert message in capsys.readouterr().err


def test_the_serve_page_takes_a_cameras_file_for_a_model_that_reads_them(lift_checkpoint, tmp_path):
    import json
    import threading

    import cv2

    from recon.core import ReconstructionPipeline
    from recon.core.reconstruct.serve import make_server, page

    from support import TIMEOUT, post

    pipe = ReconstructionPipeline.from_checkpoint(lift_checkpoint)
    assert 'name="cameras"' in page(pipe)
    server = make_server(pipe, port=0, out_dir=tmp_path / "served")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        rng = np.random.default_rng(0)
        images = [cv2.imencode(".png", rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))[1].tobytes()
                  for _ in range(2)]
        cameras = {f"shot{i}.png": c.to_json() for i, c in enumerate(random_cameras(2, 32, seed=4))}
        parts = [("r2n2_00", "shot0.png", images[0]), ("r2n2_01", "shot1.png", images[1])]
        code, result = post(server, parts + [("cameras", "cameras.json", json.dumps(cameras).encode())])
        assert code == 200, result
        assert result["inputs"] == {"view_00": "shot0.png", "view_01": "shot1.png"}
        code, result = post(server, parts)  # this model's views have no table camera: it needs theirs
        assert code == 400 and "give each view's camera (--cameras" in result["error"]
        code, result = post(server, parts + [("cameras", "cameras.json", b"{\"shot0.png\": {}}")])
        assert code == 400 and "has no camera for 'shot1.png'" in result["error"]
    finally:
        server.shutdown()
        thread.join(TIMEOUT)


def docs_python_block(heading: str) -> str:
    """The first ```python block under ``heading`` in docs/cameras.md: the recipe a user copies."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "cameras.md").read_text()
    return text.split(f"\n{heading}\n", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]


def test_the_docs_turntable_recipe_writes_cameras_round_the_object(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(docs_python_block("### From a turntable"), {})
    cameras = {k: Camera.from_json(v, k) for k, v in json.loads((tmp_path / "cameras.json").read_text()).items()}
    assert sorted(cameras) == [f"{i:02d}.png" for i in range(12)]
    for i, camera in enumerate(cameras.values()):
        azimuth, elevation = 2 * math.pi * i / 12, math.radians(20)
        expected = 2.2 * np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                                   math.sin(elevation)])
        np.testing.assert_allclose(camera.centre, expected, atol=1e-9)
        pixels, _ = camera.project(np.zeros((1, 3)))
        np.testing.assert_allclose(pixels, [[319.5, 319.5]], atol=1e-9)  # the object's centre at the image's


def test_the_docs_colmap_recipe_gives_the_cameras_colmap_was_given(tmp_path, monkeypatch):
    from scipy.spatial.transform import Rotation

    # Three cameras in the unit cube, written as COLMAP writes them for a world 4x larger, moved to `offset`.
    above = pinhole([0.3, 0.4, 2.0], 1.0, 1)  # its pose, under a camera of unequal focal lengths and sides
    truth = {"a.jpg": pinhole([1.8, -0.6, 0.9], 300.0, 320), "b.jpg": pinhole([-0.7, 1.6, 1.1], 280.0, 320),
             "c.jpg": Camera("pinhole", np.array([[310.0, 0, 150.25], [0, 305.0, 170.5], [0, 0, 1]]), above.R,
                             above.t, 300, 340)}
    scale, offset = 0.25, np.array([3.0, -1.0, 2.0])  # unit cube x' = scale (x - offset)
    cameras_txt, images_txt = ["# Camera list"], ["# Image list", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for n, (name, camera) in enumerate(truth.items(), start=1):
        (fx, _, cx), (_, fy, cy) = camera.K[:2]
        cameras_txt.append(f"{n} PINHOLE {camera.width} {camera.height} {fx} {fy} {cx + 0.5} {cy + 0.5}")
        x, y, z, w = Rotation.from_matrix(camera.R).as_quat()
        t = camera.t / scale - camera.R @ offset  # x_c / scale = R (x - offset) + t / scale in COLMAP's units
        images_txt += [f"{n} {w} {x} {y} {z} {' '.join(map(str, t))} {n} {name}", "1.0 2.0 -1"]
    corners = offset + (np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T / scale)
    points = [f"{i} {' '.join(map(str, p))} 128 128 128 0.5" for i, p in enumerate(np.repeat(corners, 5, axis=0))]
    for file, lines in (("cameras.txt", cameras_txt), ("images.txt", images_txt), ("points3D.txt", points)):
        (tmp_path / file).write_text("\n".join(lines) + "\n")
    monkeypatch.chdir(tmp_path)
    exec(docs_python_block("### From COLMAP"), {})
    written = json.loads((tmp_path / "cameras.json").read_text())
    assert sorted(written) == sorted(truth)
    inside = np.random.default_rng(0).uniform(-0.5, 0.5, (50, 3))
    for name, camera in truth.items():
        got = Camera.from_json(written[name], name)
        for a, b in zip(got.project(inside), camera.project(inside)):
            np.testing.assert_allclose(a, b, atol=1e-4)
