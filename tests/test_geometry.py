"""The view geometry of docs/conventions.md."""

import dataclasses

import numpy as np
import pytest
import torch

from recon.core.contracts.geometry import (
    VIEW_NAMES,
    ViewError,
    as_seen_from,
    camera_to_grid,
    check_views,
    extrude,
    grid_to_camera,
    hull_intervals,
    interval_volume,
    opposite_view,
    project_mask,
    ray_intervals,
    view_symmetries,
    visual_hull,
    voxel_centres,
    world_to_image,
)

from support import solid_ball


@pytest.fixture
def grid():
    return np.random.default_rng(0).random((8, 8, 8)) > 0.6


def test_front_mask_is_the_conventions_formula(grid):
    np.testing.assert_array_equal(project_mask(grid, "front"), np.flipud(grid.any(axis=1).T))


def test_one_voxel_lands_where_the_table_says():
    # A voxel at high x, low y, high z: right of the front camera, near it, at the top.
    g = np.zeros((8, 8, 8), bool)
    g[6, 1, 7] = True
    where = {v: tuple(np.argwhere(project_mask(g, v))[0]) for v in VIEW_NAMES}
    assert where["front"] == (0, 6)  # row 0 is the top; columns run along +x
    assert where["back"] == (0, 1)  # columns run along -x
    assert where["left"] == (0, 6)  # columns run along -y: y=1 is near the right edge
    assert where["right"] == (0, 1)  # columns run along +y
    assert where["top"] == (6, 6)  # rows run along -y (row 0 at y=+0.5), columns along +x


def test_mirror_views(grid):
    np.testing.assert_array_equal(project_mask(grid, "back"), np.fliplr(project_mask(grid, "front")))
    np.testing.assert_array_equal(project_mask(grid, "left"), np.fliplr(project_mask(grid, "right")))


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_camera_round_trip_numpy_and_torch(grid, view):
    np.testing.assert_array_equal(camera_to_grid(grid_to_camera(grid, view), view), grid)
    t = torch.from_numpy(grid).unsqueeze(0)
    assert torch.equal(camera_to_grid(grid_to_camera(t, view), view), t)
    np.testing.assert_array_equal(grid_to_camera(t, view)[0].numpy(), grid_to_camera(grid, view))


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_extrusion_projects_back_to_its_mask(grid, view):
    mask = project_mask(grid, view)
    np.testing.assert_array_equal(project_mask(extrude(mask, view), view), mask)


def test_visual_hull_contains_the_object_and_is_carved(grid):
    masks = {v: project_mask(grid, v) for v in VIEW_NAMES}
    hull = visual_hull(masks, 8)
    assert (hull >= grid).all()
    np.testing.assert_array_equal(visual_hull(masks, 8), visual_hull(dict(reversed(masks.items())), 8))


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_world_to_image_agrees_with_the_masks(grid, view):
    # Every occupied voxel centre projects into a pixel its view's mask has set.
    r = grid.shape[0]
    u, v, _ = world_to_image(voxel_centres(r)[grid], view)
    cols = np.floor((u + 1) / 2 * r).astype(int)
    rows = np.floor((v + 1) / 2 * r).astype(int)
    assert project_mask(grid, view)[rows, cols].all()


def test_check_views_errors():
    assert check_views(["top", "front"]) == ("top", "front")
    with pytest.raises(ViewError, match="unknown view 'side'"):
        check_views(["side"])
    with pytest.raises(ViewError, match="given more than once"):
        check_views(["front", "front"])
    with pytest.raises(ViewError, match="no views"):
        check_views([])


def test_ray_intervals_of_a_convex_object_intersect_to_the_object():
    ball = solid_ball(16)
    voxels = torch.from_numpy(ball)[None]
    carved = torch.ones_like(voxels)
    for view in VIEW_NAMES:
        hit, near, far = ray_intervals(voxels, view)
        np.testing.assert_array_equal(hit[0].numpy(), project_mask(ball, view))
        interval = interval_volume(hit, near, far, view)
        assert (interval >= voxels).all()  # each view's interval holds the object
        carved &= interval
    np.testing.assert_array_equal(carved[0].numpy(), ball)
    # The silhouettes alone carve less: the hull of a ball from five axis views is larger.
    hull = visual_hull({v: project_mask(ball, v) for v in VIEW_NAMES}, 16)
    assert (ball <= hull).all() and hull.sum() > ball.sum()


def test_ray_intervals_measure_depth_from_the_camera():
    voxels = torch.zeros(1, 8, 8, 8, dtype=torch.bool)
    voxels[0, 3, 2:5, 4] = True  # y from 2 to 4: the front camera (looking along +y) meets y = 2 first
    hit, near, far = ray_intervals(voxels, "front")
    row, col = 7 - 4, 3  # front: column along +x, row along -z
    assert hit[0, row, col] and hit.sum() == 1
    assert (float(near[0, row, col]), float(far[0, row, col])) == (2 / 8, 5 / 8)
    hit, near, far = ray_intervals(voxels, "back")  # looking along -y: meets y = 4 first
    assert (float(near[0, row, 7 - col]), float(far[0, row, 7 - col])) == (3 / 8, 6 / 8)
    assert float(near.sum()) == 3 / 8  # rays that hit nothing read 0


def test_opposite_views_see_the_same_rays_from_the_other_side():
    voxels = torch.from_numpy(np.random.default_rng(3).random((2, 8, 8, 8)) > 0.6)
    assert [opposite_view(v, VIEW_NAMES) for v in VIEW_NAMES] == ["back", "right", "left", "front", None]
    assert opposite_view("front", ("front", "left", "top")) is None
    for view, other in (("front", "back"), ("left", "right"), ("right", "left")):
        hit, near, far = ray_intervals(voxels, view)
        other_hit, other_near, other_far = ray_intervals(voxels, other)
        torch.testing.assert_close(as_seen_from(other_hit.float(), other, view), hit.float())
        # Where one view's rays leave the object the other's enter it, depths counted the other way.
        torch.testing.assert_close(torch.where(hit, 1 - as_seen_from(other_near, other, view), 0.0), far)
        torch.testing.assert_close(torch.where(hit, 1 - as_seen_from(other_far, other, view), 0.0), near)
    with pytest.raises(ViewError, match="look along different axes"):
        as_seen_from(near, "front", "top")


def test_hull_intervals_are_the_rays_through_the_visual_hull_and_bound_the_objects():
    ball = solid_ball(16)
    hits = torch.stack([torch.from_numpy(project_mask(ball, v)) for v in VIEW_NAMES])[None]  # [1, V, R, R]
    hit, near, far = hull_intervals(hits, VIEW_NAMES)
    hull = torch.from_numpy(visual_hull({v: project_mask(ball, v) for v in VIEW_NAMES}, 16))
    for i, view in enumerate(VIEW_NAMES):
        for got, expected in zip((hit, near, far), ray_intervals(hull, view)):
            torch.testing.assert_close(got[0, i], expected)
        _, ball_near, ball_far = ray_intervals(torch.from_numpy(ball), view)
        assert (near[0, i] <= ball_near).all() and (far[0, i] >= ball_far).all()
        assert (near[0, i] < ball_near).any()  # the ball is rounder than its hull
    # A box's silhouettes fix it: its hull's intervals are its own.
    box = torch.zeros(16, 16, 16, dtype=torch.bool)
    box[2:9, 5:14, 3:7] = True
    masks = torch.stack([torch.from_numpy(project_mask(box.numpy(), v)) for v in VIEW_NAMES])
    _, near, far = hull_intervals(masks, VIEW_NAMES)
    for i, view in enumerate(VIEW_NAMES):
        _, box_near, box_far = ray_intervals(box, view)
        torch.testing.assert_close((near[i], far[i]), (box_near, box_far))


def test_a_sharp_soft_interval_is_the_exact_one():
    voxels = torch.from_numpy(solid_ball(16))[None]
    for view in VIEW_NAMES:
        hit, near, far = ray_intervals(voxels, view)
        exact = interval_volume(hit, near, far, view)
        soft = interval_volume(hit.float(), near, far, view, sharpness=50.0)
        assert float((soft - exact.float()).abs().max()) < 1e-6


def test_view_symmetries_are_the_turns_that_keep_up_up():
    turns = view_symmetries(VIEW_NAMES)
    assert len(turns) == 8 and (turns[0].axes, turns[0].signs) == ((0, 1, 2), (1, 1, 1))
    assert all(t.axes[2] == 2 and t.signs[2] == 1 for t in turns)
    assert sorted(turns[0].sources) == list(range(5))
    # The front view alone: only the mirror in x maps it onto itself and keeps up up.
    assert [(t.axes, t.signs) for t in view_symmetries(("front",))] == [((0, 1, 2), (1, 1, 1)), ((0, 1, 2), (-1, 1, 1))]
    with pytest.raises(ViewError, match="'r2n2_00' has no camera in the geometry's table"):
        view_symmetries(("front", "r2n2_00"))


def test_a_turned_sample_is_what_the_renderer_draws_of_the_turned_scene():
    """For the turns that are rotations, render the scene turned (pose and light), and compare
    with the views turned by the symmetry: the same pixels, the same colours."""
    from recon.core.data.pose import Pose
    from recon.core.data.render import background, random_appearance, render_view
    from recon.core.data.shapes import random_shape

    rng = np.random.default_rng(3)
    shape, look = random_shape("prism", rng), random_appearance(rng)
    angle = rng.uniform(0, np.pi)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    pose = Pose(np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis], 0.8, np.array([0.05, -0.1, 0.02]))

    def render(pose, look):
        ground = background(look.background, 24, np.random.default_rng(0))
        views = [render_view(shape, pose, look, v, ground) for v in VIEW_NAMES]
        return np.stack([v[0] for v in views]).transpose(0, 3, 1, 2), np.stack([v[1] for v in views])

    images, masks = render(pose, look)
    rotations = 0
    for turn in view_symmetries(VIEW_NAMES):
        matrix = np.zeros((3, 3))
        matrix[range(3), turn.axes] = turn.signs
        if np.linalg.det(matrix) < 0:
            continue  # a mirror: no pose draws it
        rotations += 1
        half = np.arctan2(matrix[1, 0], matrix[0, 0]) / 2  # a turn about z
        w, x, y, z = pose.quaternion
        q = np.array(
            [
                np.cos(half) * w - np.sin(half) * z,
                np.cos(half) * x - np.sin(half) * y,
                np.cos(half) * y + np.sin(half) * x,
                np.cos(half) * z + np.sin(half) * w,
            ]
        )
        turned_pose = Pose(q, pose.scale, matrix @ pose.translation)
        np.testing.assert_allclose(turned_pose.rotation, matrix @ pose.rotation, atol=1e-12)
        turned_look = dataclasses.replace(look, light=tuple(matrix @ np.asarray(look.light)))
        drawn_images, drawn_masks = render(turned_pose, turned_look)
        np.testing.assert_array_equal(turn.views(masks), drawn_masks)
        inside = np.repeat(drawn_masks[:, None] > 0, 3, axis=1)  # backgrounds are drawn at random
        assert np.abs(turn.views(images)[inside].astype(int) - drawn_images[inside]).max() <= 1
    assert rotations == 4


def test_a_turned_grid_and_its_points_move_together(grid):
    points = (np.argwhere(grid) + 0.5) / grid.shape[0] - 0.5
    for turn in view_symmetries(VIEW_NAMES):
        turned = turn.grid(grid)
        index = np.floor((turn.points(points) + 0.5) * grid.shape[0]).astype(int)
        assert turned[tuple(index.T)].all() and turned.sum() == grid.sum()
        torch.testing.assert_close(turn.grid(torch.from_numpy(grid)), torch.from_numpy(np.ascontiguousarray(turned)))
        for i, view in enumerate(VIEW_NAMES):
            seen = turn.views(np.stack([project_mask(grid, v) for v in VIEW_NAMES]))[i]
            np.testing.assert_array_equal(seen, project_mask(turned, view))


def test_ungrid_turns_a_grid_back(grid):
    for views in (VIEW_NAMES, ("front",), ("front", "top")):
        for turn in view_symmetries(views):
            np.testing.assert_array_equal(turn.ungrid(turn.grid(grid)), grid)
            batch = torch.from_numpy(np.stack([grid, ~grid]))
            assert torch.equal(turn.ungrid(turn.grid(batch)), batch)
    turns = view_symmetries(VIEW_NAMES)
    assert any(not np.array_equal(t.ungrid(grid), t.grid(grid)) for t in turns)  # not every turn is its own inverse
