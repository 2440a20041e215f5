"""The lifting fuser and its neighbours: geometry against docs/conventions.md, resampling, view sets,
and the unet2d / unet3d stages."""

import numpy as np
import pytest
import torch

from recon.core import (
    BuildContext,
    FeatureSpec,
    PipelineError,
    ShapeError,
    build_model,
    build_stage,
    load_pipeline,
)
from recon.core.contracts.geometry import (
    VIEW_NAMES,
    VIEWS,
    extrude,
    hull_intervals,
    lift,
    ray_intervals,
    sampling_grid,
    visual_hull,
)
from recon.plugins.fusers.lift import _CARVED_AT_ZERO

from support import TINY, solid_ball

RNG = np.random.default_rng(0)


def lift_fuser(map_channels=1, size=16, resolution=16, **params):
    ctx = BuildContext(VIEW_NAMES, 32, resolution, FeatureSpec("spatial", map_channels, (size, size)))
    return build_stage("fuser", {"type": "lift", "params": params}, ctx)


def random_masks(views, size):
    # Blobs rather than noise: a mis-oriented view then moves whole regions of the hull.
    coarse = RNG.random((len(views), size // 4, size // 4)) > 0.4
    return {v: np.kron(m, np.ones((4, 4), dtype=bool)) for v, m in zip(views, coarse)}


def as_maps(masks, views):
    return torch.from_numpy(np.stack([masks[v] for v in views]).astype(np.float32))[None, :, None]


@pytest.mark.parametrize("view", VIEW_NAMES)
def test_lifting_one_mask_is_its_extrusion(view):
    mask = random_masks([view], 16)[view]
    lifted = lift_fuser(sampling="bilinear").lift(as_maps({view: mask}, [view]), (view,))
    np.testing.assert_array_equal(lifted[0, 0, 0].numpy(), extrude(mask, view).astype(np.float32))


@pytest.mark.parametrize("resolution", [16, 32])
def test_min_over_the_five_masks_is_the_visual_hull_exactly(resolution):
    masks = random_masks(VIEW_NAMES, resolution)
    fused = (
        lift_fuser(size=resolution, resolution=resolution, fusion=["min"])
        .forward(as_maps(masks, VIEW_NAMES), VIEW_NAMES)
        .fused
    )
    np.testing.assert_array_equal(fused[0, 0].numpy() > 0.5, visual_hull(masks, resolution))
    assert set(np.unique(fused.numpy())) <= {0.0, 1.0}


def test_front_view_follows_the_conventions_formula():
    # docs/conventions.md: at H = W = R the front mask is np.flipud(voxels.any(axis=1).T).
    voxels = np.zeros((16, 16, 16), dtype=bool)
    voxels[2:5, 3:9, 10:15] = True
    front = np.flipud(voxels.any(axis=1).T)
    lifted = lift_fuser().lift(as_maps({"front": front}, ["front"]), ("front",))[0, 0, 0].numpy() > 0.5
    assert (voxels <= lifted).all()
    np.testing.assert_array_equal(np.flipud(lifted.any(axis=1).T), front)


def test_a_map_finer_than_the_grid_is_sampled_at_the_voxel_centres():
    # A map that holds each pixel centre's u coordinate: bilinear sampling returns u exactly.
    size, r = 64, 16
    u = (np.arange(size) + 0.5) / size * 2 - 1
    maps = torch.from_numpy(np.broadcast_to(u, (size, size)).astype(np.float32))[None, None, None]
    lifted = lift_fuser(size=size, resolution=r).lift(maps, ("front",))[0, 0, 0].numpy()
    x_centres = (np.arange(r) + 0.5) / r - 0.5
    np.testing.assert_allclose(lifted, np.broadcast_to(2 * x_centres[:, None, None], (r, r, r)), atol=1e-6)


@pytest.mark.parametrize("view", VIEW_NAMES)
@pytest.mark.parametrize(
    "size, r, mode", [(16, 16, "bilinear"), (24, 8, "bilinear"), (6, 16, "bilinear"), (4, 16, "nearest")]
)
def test_lift_samples_the_points_of_sampling_grid(view, size, r, mode):
    # The broadcast is the geometry's shortcut; grid_sample at the voxel centres' projections is
    # its definition, for any camera.
    maps = torch.randn(2, 3, size, size)
    points = torch.from_numpy(sampling_grid(view, r)).float().reshape(1, r, r * r, 2).expand(2, -1, -1, -1)
    expected = torch.nn.functional.grid_sample(maps, points, mode=mode, padding_mode="border", align_corners=False)
    torch.testing.assert_close(lift(maps, view, r, mode), expected.reshape(2, 3, r, r, r), atol=1e-5, rtol=1e-5)


def test_a_map_coarser_than_the_grid_is_upsampled():
    masks = random_masks(VIEW_NAMES, 8)
    fine = {v: np.kron(m, np.ones((4, 4), dtype=bool)) for v, m in masks.items()}
    fused = (
        lift_fuser(size=8, resolution=32, fusion=["min"], sampling="nearest")
        .forward(as_maps(masks, VIEW_NAMES), VIEW_NAMES)
        .fused
    )
    np.testing.assert_array_equal(fused[0, 0].numpy() > 0.5, visual_hull(fine, 32))


FUSIONS = [["mean"], ["max"], ["min"], ["attention"], ["mean", "max", "attention"]]


@pytest.mark.parametrize("fusion", FUSIONS, ids="-".join)
def test_any_subset_and_order_of_views(fusion):
    torch.manual_seed(0)
    fuser = lift_fuser(map_channels=4, size=8, resolution=8, fusion=fusion)
    features = torch.randn(2, 5, 4, 8, 8)
    reference = fuser(features, VIEW_NAMES).fused
    order = [4, 2, 0, 3, 1]
    shuffled = fuser(features[:, order], tuple(VIEW_NAMES[i] for i in order)).fused
    torch.testing.assert_close(shuffled, reference)
    pair = fuser(features[:, [4, 0]], ("top", "front"))
    assert pair.fused.shape == reference.shape
    torch.testing.assert_close(pair.fused, fuser(features[:, [0, 4]], ("front", "top")).fused)
    if "attention" in fusion:
        assert pair.weights.shape == (2, 2, 8, 8, 8)
        torch.testing.assert_close(pair.weights.sum(dim=1), torch.ones(2, 8, 8, 8))


def test_lifted_volumes_are_strided_views_of_their_maps():
    maps = torch.randn(2, 3, 8, 8)
    for view in VIEW_NAMES:
        volume = lift(maps, view, 8)
        assert volume.shape == (2, 3, 8, 8, 8) and volume.untyped_storage().nbytes() == maps.numel() * 4, view


def _plain_statistics(features, views, fusion, r):
    """The statistics as autograd composes them: the views stacked, reduced over."""
    stacked = torch.stack([lift(features[:, i], name, r) for i, name in enumerate(views)], dim=1)
    reduce = {
        "min": lambda v: v.min(dim=1).values,
        "max": lambda v: v.max(dim=1).values,
        "mean": lambda v: v.mean(dim=1),
    }
    return torch.cat([reduce[s](stacked) for s in fusion], dim=1)


@pytest.mark.parametrize("fusion", [["min"], ["mean", "max"], ["max", "min", "mean"]], ids="-".join)
def test_fused_statistics_and_their_gradients_are_autograds(fusion):
    torch.manual_seed(0)
    features = torch.randn(2, 5, 3, 8, 8, requires_grad=True)
    upstream = torch.randn(2, 3 * len(fusion), 8, 8, 8)
    results = []
    for fn in (
        lambda: lift_fuser(map_channels=3, size=8, resolution=8, fusion=fusion)(features, VIEW_NAMES).fused,
        lambda: _plain_statistics(features, VIEW_NAMES, fusion, 8),
    ):
        features.grad = None
        out = fn()
        (out * upstream).sum().backward()
        results.append((out.detach(), features.grad))
    for ours, plain in zip(*results):
        torch.testing.assert_close(ours, plain)


def test_views_that_tie_each_get_the_gradient_of_their_minimum():
    # torch.min gives a tied voxel's gradient to one view; the fused statistics give it to each.
    features = torch.zeros(1, 5, 1, 4, 4, requires_grad=True)
    fused = lift_fuser(size=4, resolution=4, fusion=["min"])(features, VIEW_NAMES).fused
    fused.sum().backward()
    torch.testing.assert_close(features.grad, torch.full_like(features, 4.0))  # 4 voxels along each ray


@pytest.mark.parametrize("intervals", [False, True])
@pytest.mark.parametrize("fusion", [["min", "pairs", "mean", "max"], ["pairs", "max"]])
def test_the_projection_is_the_1x1x1_convolution_of_the_statistics_in_their_order(intervals, fusion):
    torch.manual_seed(0)
    features = torch.randn(2, 5, 5, 8, 8)
    params = dict(map_channels=5, size=8, resolution=8, fusion=fusion, intervals=intervals)
    projected, statistics = lift_fuser(channels=6, **params), lift_fuser(**params)
    expected = projected.project(statistics(features, VIEW_NAMES).fused)
    torch.testing.assert_close(projected(features, VIEW_NAMES).fused, expected, rtol=1e-4, atol=1e-5)


def test_projection_and_statistics_set_the_channels():
    assert lift_fuser(map_channels=4, fusion=["mean", "max"]).out_spec == FeatureSpec("volume", 8, (16,))
    assert lift_fuser(map_channels=4, fusion=["mean", "max"], channels=6).out_spec == FeatureSpec("volume", 6, (16,))


@pytest.mark.parametrize("stride, size, expected", [(1, 32, 32), (2, 32, 16), (4, 30, 8), (8, 64, 8)])
def test_unet2d_map_size(stride, size, expected):
    ctx = BuildContext(VIEW_NAMES, size, 16)
    enc = build_stage("encoder", {"type": "unet2d", "params": {"stride": stride, "out_channels": 5}}, ctx)
    out = enc(torch.randn(1, 2, 3, size, size))
    assert out.shape == (1, 2, 5, expected, expected) == enc.out_spec.expected_shape(1, 2)


def test_unet2d_refuses_a_stride_beyond_its_levels():
    with pytest.raises(Exception, match="power of two up to 4"):
        build_stage(
            "encoder",
            {"type": "unet2d", "params": {"channels": [8, 8, 8], "stride": 8}},
            BuildContext(VIEW_NAMES, 32, 16),
        )


@pytest.mark.parametrize("upsample", ["shuffle", "trilinear"])
@pytest.mark.parametrize("side, resolution", [(8, 16), (8, 32), (16, 16)])
def test_unet3d_reaches_the_resolution(upsample, side, resolution):
    ctx = BuildContext(VIEW_NAMES, 32, resolution, FeatureSpec("volume", 3, (side,)))
    dec = build_stage("decoder", {"type": "unet3d", "params": {"channels": [4, 8], "upsample": upsample}}, ctx)
    fused = torch.randn(2, 3, side, side, side, requires_grad=True)
    logits = dec(fused)
    assert logits.shape == (2, resolution, resolution, resolution)
    logits.square().mean().backward()
    assert fused.grad.abs().sum() > 0 and all(p.grad is not None for p in dec.parameters())


def test_shuffle_puts_each_voxels_children_under_it():
    ctx = BuildContext(VIEW_NAMES, 32, 16, FeatureSpec("volume", 1, (8,)))
    dec = build_stage("decoder", {"type": "unet3d", "params": {"channels": [2], "batch_norm": False}}, ctx)
    # Only the first child channel (offset 0, 0, 0) on: the logits peak at even indices only.
    with torch.no_grad():
        dec.head.weight.zero_()
        dec.head.bias.copy_(torch.tensor([1.0] + [0.0] * 7))
    logits = dec(torch.zeros(1, 1, 8, 8, 8))[0]
    assert (logits[::2, ::2, ::2] == 1).all() and logits.sum() == 8**3


@pytest.mark.parametrize("depth", [1, 2])
def test_unet3d_depth_sets_how_far_each_voxel_reads(depth):
    # One level, a 1x1x1 head: each output voxel reads the input within depth voxels of its own.
    ctx = BuildContext(VIEW_NAMES, 32, 16, FeatureSpec("volume", 2, (16,)))
    dec = build_stage("decoder", {"type": "unet3d", "params": {"channels": [2], "depth": depth}}, ctx).eval()
    with torch.no_grad():  # positive weights and inputs: no ReLU closes a path
        for p in dec.parameters():
            p.abs_()
    fused = torch.rand(1, 2, 16, 16, 16, requires_grad=True)
    dec(fused)[0, 8, 8, 8].backward()
    read = fused.grad.abs().sum(dim=(0, 1)) > 0
    side = 2 * depth + 1
    assert read.sum() == side**3 and read[8 - depth : 9 + depth, 8 - depth : 9 + depth, 8 - depth : 9 + depth].all()


@pytest.mark.parametrize("group_norm, alone", [(0, False), (2, True)])
def test_unet3d_group_norm_normalises_each_sample_by_itself_in_training(group_norm, alone):
    # Batch norm's training output of one sample depends on the others in its batch; group norm's does not.
    ctx = BuildContext(VIEW_NAMES, 32, 16, FeatureSpec("volume", 3, (8,)))
    params = {"channels": [4, 8], "upsample": "trilinear", "group_norm": group_norm}
    dec = build_stage("decoder", {"type": "unet3d", "params": params}, ctx).train()
    assert any(isinstance(m, torch.nn.GroupNorm) for m in dec.modules()) == alone
    a, b, c = torch.randn(3, 1, 3, 8, 8, 8).unbind()
    first = dec(torch.cat([a, b]))[0]
    assert torch.allclose(first, dec(torch.cat([a, c * 3]))[0], atol=1e-5) == alone
    assert torch.allclose(dec.eval()(a)[0], first, atol=1e-5) == alone  # evaluation normalises as training did


@pytest.mark.parametrize(
    "side, params, match",
    [
        (12, {}, "divided by a power of two"),
        (16, {"channels": [4] * 6}, "divisible by 32"),
        (16, {"channels": [4, 6], "group_norm": 4}, "group_norm 4 needs channels that divide by it; 6 do not"),
        (16, {"group_norm": 4, "batch_norm": False}, "group_norm takes batch norm's place"),
    ],
)
def test_unet3d_refuses_shapes_it_cannot_serve(side, params, match):
    ctx = BuildContext(VIEW_NAMES, 32, 16, FeatureSpec("volume", 3, (side,)))
    with pytest.raises(PipelineError, match=match):
        build_stage("decoder", {"type": "unet3d", "params": params}, ctx)


@pytest.mark.parametrize("name", ["recon_lift_cpu", "recon_lift"])
def test_lift_pipelines_train_a_step_at_tiny_size(name):
    spec = load_pipeline(
        name,
        [
            "data.image_size=32",
            "data.resolution=32",
            "model.fuser.params.resolution=16",
            "model.decoder.params.resolution=32",
        ],
    )
    model = build_model(spec)
    images = torch.randn(2, 5, 3, 32, 32)
    logits = model(images).logits
    assert logits.shape == (2, 32, 32, 32)
    logits.mean().backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    if model.fuser.any_views:  # trained on five views, it serves two in another order
        assert model(images[:, [4, 0]], ("top", "front")).logits.shape == (2, 32, 32, 32)
    else:  # photo-consistency has a channel for each pair of its own views
        with pytest.raises(
            ShapeError, match="serves exactly the views it was trained on, in order: front, left, right, back, top"
        ):
            model(images[:, [4, 0]], ("top", "front"))
    assert name != "recon_lift" or model.fuser.any_views


def test_learned_hull_trains_a_step_from_masks():
    spec = load_pipeline(
        "learned_hull_cpu",
        [
            "data.image_size=32",
            "data.resolution=32",
            "model.encoder.params.size=16",
            "model.fuser.params.resolution=16",
            "model.decoder.params.resolution=32",
        ],
    )
    model = build_model(spec)
    masks = torch.from_numpy(
        np.stack([np.stack(list(random_masks(VIEW_NAMES, 32).values())) for _ in range(2)])
    ).float()
    logits = model(torch.randn(2, 5, 3, 32, 32), masks=masks).logits
    assert logits.shape == (2, 32, 32, 32)
    logits.mean().backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)


def ball_grid(r):
    return torch.from_numpy(solid_ball(r))[None].float()


def true_ray_maps(voxels, views, depth_maps=None):
    """Encoder maps [1, V, 3, R, R] whose channel 0 gives the target's own hits, and channels 1-2
    its entry and exit as the fuser reads them: fractions of the hull's span along each ray
    (or ``depth_maps`` everywhere)."""
    rays = [ray_intervals(voxels > 0.5, view) for view in views]
    hit, near, far = (torch.stack([ray[k] for ray in rays], dim=1) for k in range(3))
    _, low, high = hull_intervals(hit, views)
    span = (high - low).clamp(min=1e-6)
    if depth_maps is None:
        into, out = (near - low) / span - _CARVED_AT_ZERO, (high - far) / span - _CARVED_AT_ZERO
    else:
        into = out = torch.full_like(near, depth_maps)
    return torch.stack([torch.where(hit, 20.0, -20.0), into, out], dim=2)


def test_intervals_from_the_true_rays_carve_the_object_and_cost_nothing():
    voxels = ball_grid(16)
    fuser = lift_fuser(map_channels=3, fusion=["min"], intervals=True, sharpness=50.0)
    out = fuser(true_ray_maps(voxels, VIEW_NAMES), VIEW_NAMES)
    assert out.fused.shape == (1, 4, 16, 16, 16)  # three lifted channels and the carved one
    np.testing.assert_array_equal(out.fused[0, 3].numpy() > 0.5, voxels[0].numpy() > 0.5)
    losses = fuser.auxiliary_losses(out.aux, voxels)
    assert set(losses) == {"interval_hit", "interval_depth"}
    assert float(losses["interval_depth"]) < 1e-5 and float(losses["interval_hit"]) < 1e-6
    # The target at twice the lifted resolution is pooled to it: the same ball, the same losses.
    fine = torch.nn.functional.interpolate(voxels[:, None], scale_factor=2)[:, 0]
    assert float(fuser.auxiliary_losses(out.aux, fine)["interval_depth"]) < 1e-5


def test_depths_at_the_ends_of_the_hulls_span_carve_the_visual_hull():
    voxels = ball_grid(16)
    fuser = lift_fuser(map_channels=3, fusion=["min"], intervals=True, sharpness=50.0)
    out = fuser(true_ray_maps(voxels, VIEW_NAMES, depth_maps=-_CARVED_AT_ZERO), VIEW_NAMES)
    masks = {view: ray_intervals(voxels[0] > 0.5, view)[0].numpy() for view in VIEW_NAMES}
    np.testing.assert_array_equal(out.fused[0, 3].numpy() > 0.5, visual_hull(masks, 16))
    # The ball is rounder than its hull: the carving is exact only where the depths are.
    assert float(fuser.auxiliary_losses(out.aux, voxels)["interval_depth"]) > 0.01


def test_opposite_exits_are_read_off_the_opposite_views_entries():
    voxels = ball_grid(16)
    fuser = lift_fuser(map_channels=3, fusion=["min"], intervals=True, sharpness=50.0, exits="opposite")
    maps = true_ray_maps(voxels, VIEW_NAMES)
    looked_back = [i for i, view in enumerate(VIEW_NAMES) if view != "top"]
    maps[:, looked_back, 2] = 7.0  # exits no ray could have: unread where the opposite view is given
    out = fuser(maps, VIEW_NAMES)
    np.testing.assert_array_equal(out.fused[0, 3].numpy() > 0.5, voxels[0].numpy() > 0.5)
    assert float(fuser.auxiliary_losses(out.aux, voxels)["interval_depth"].detach()) < 1e-5
    # An exit's error teaches the opposite view's entry, and the unread exits learn nothing.
    wrong = true_ray_maps(voxels, VIEW_NAMES)
    wrong[:, VIEW_NAMES.index("back"), 1] += 0.5
    wrong.requires_grad_(True)
    fuser.auxiliary_losses(fuser(wrong, VIEW_NAMES).aux, voxels)["interval_depth"].backward()
    assert (wrong.grad[:, looked_back, 2] == 0).all()
    assert wrong.grad[:, VIEW_NAMES.index("back"), 1].abs().sum() > 0
    # A view with none looking back predicts its own exits, as with exits: predicted.
    own = lift_fuser(map_channels=3, fusion=["min"], intervals=True, sharpness=50.0)
    for views in (("front", "left", "top"), VIEW_NAMES[-1:]):
        picked = maps[:, [VIEW_NAMES.index(v) for v in views]]
        torch.testing.assert_close(fuser(picked, views).aux["far"], own(picked, views).aux["far"])


def test_inside_hull_bounds_the_voxels_by_the_hull_of_the_predicted_silhouettes():
    voxels = ball_grid(16)
    fuser = lift_fuser(map_channels=3, fusion=["min"], intervals=True, inside_hull=True)
    masks = random_masks(VIEW_NAMES, 16)
    maps = true_ray_maps(voxels, VIEW_NAMES)
    maps[0, :, 0] = torch.where(as_maps(masks, VIEW_NAMES)[0, :, 0] > 0.5, 20.0, -20.0)
    out = fuser(maps, VIEW_NAMES)
    np.testing.assert_array_equal(fuser.bound(out, 16)[0].numpy() > 0, visual_hull(masks, 16))
    # At twice the side the hull is the same, each voxel split into its eight.
    fine = fuser.bound(out, 32)[0].numpy() > 0
    np.testing.assert_array_equal(fine, np.kron(visual_hull(masks, 16), np.ones((2, 2, 2), dtype=bool)))
    assert lift_fuser(map_channels=3, fusion=["min"], intervals=True).bound(out, 16) is None


def test_hull_misses_keeps_the_voxels_that_all_but_n_silhouettes_hold():
    fuser = lift_fuser(map_channels=3, fusion=["min"], intervals=True, inside_hull=True, hull_misses=1)
    masks = random_masks(VIEW_NAMES, 16)
    maps = true_ray_maps(ball_grid(16), VIEW_NAMES)
    maps[0, :, 0] = torch.where(as_maps(masks, VIEW_NAMES)[0, :, 0] > 0.5, 20.0, -20.0)
    out = fuser(maps, VIEW_NAMES)
    holding = sum(extrude(masks[v], v).astype(int) for v in VIEW_NAMES)  # views holding each voxel
    kept = fuser.bound(out, 16)[0].numpy() > 0
    np.testing.assert_array_equal(kept, holding >= len(VIEW_NAMES) - 1)
    assert (kept & ~visual_hull(masks, 16)).any()  # some voxel one silhouette carves is forgiven
    # Never every view forgiven: with two misses asked of two views, one view's silhouette still bounds.
    two = ("front", "top")
    fuser.hull_misses = 2
    kept = fuser.bound(fuser(maps[:, [VIEW_NAMES.index(v) for v in two]], two), 16)[0].numpy() > 0
    holding = sum(extrude(masks[v], v).astype(int) for v in two)
    np.testing.assert_array_equal(kept, holding >= 1)
    with pytest.raises(PipelineError, match="hull_misses sets which voxels inside_hull keeps, and inside_hull is"):
        load_pipeline("recon_lift_cpu", ["model.fuser.params.hull_misses=1"])


def test_a_model_inside_its_hull_predicts_nothing_outside_it_and_teaches_the_silhouettes():
    spec = load_pipeline(
        "recon_lift_general_cpu",
        ["data.image_size=32", "data.resolution=32", "model.fuser.params.resolution=16",
         "model.decoder.params.resolution=32"],
    )
    model = build_model(spec)
    images = torch.randn(2, 5, 3, 32, 32)
    out = model(images)
    fused = model.fuser(model.encoder.encode(images, None), VIEW_NAMES)
    free, hull = model.decoder(fused.fused), model.fuser.bound(fused, 32)
    torch.testing.assert_close(out.logits, torch.minimum(free, hull))
    assert (hull < free).any() and (hull > free).any()  # both the hull and the decoder carve somewhere
    # The voxels the hull caps send the model's loss to the silhouettes' maps (channel 0) alone.
    features = model.encoder.encode(images, None).detach().requires_grad_(True)
    fused = model.fuser(features, VIEW_NAMES)
    capped = model.fuser.bound(fused, 32) < model.decoder(fused.fused)
    torch.minimum(model.decoder(fused.fused), model.fuser.bound(fused, 32))[capped].sum().backward()
    assert features.grad[:, :, 0].abs().sum() > 0 and not features.grad[:, :, 1:].any()
    with pytest.raises(PipelineError, match="inside_hull carves inside the intervals' predicted silhouettes"):
        load_pipeline("recon_lift_general_cpu", ["model.fuser.params.intervals=false",
                                                 "model.fuser.params.exits=predicted"])


def test_settings_that_need_another_are_refused_by_the_params():
    with pytest.raises(
        PipelineError,
        match=r"model.fuser.params\n.*exits sets where the intervals' rays leave the object, "
        "and intervals is false",
    ):
        load_pipeline("recon_lift_cpu", ["model.fuser.params.intervals=false"])
    with pytest.raises(PipelineError, match="pair_channels sets how pairs and variance compare, and fusion has neit"):
        load_pipeline("recon_lift_cpu", ["model.fuser.params.fusion=[min, max]"])


def test_wrong_intervals_cost_and_teach_the_encoder_maps():
    voxels = ball_grid(16)
    fuser = lift_fuser(map_channels=3, intervals=True, interval_weight=0.5)
    grads = []
    for early in (2.0, 30.0):  # every ray enters too early, by 2 or by 30 of its hull's spans
        maps = true_ray_maps(voxels, VIEW_NAMES)
        # Rays the ball enters past the hull's own entry, where an earlier entry is a wrong one.
        deeper = (maps[:, :, 0] > 0) & (maps[:, :, 1] > 0.01 - _CARVED_AT_ZERO)
        maps[:, :, 1] -= early
        maps.requires_grad_(True)
        losses = fuser.auxiliary_losses(fuser(maps, VIEW_NAMES).aux, voxels)
        assert float(losses["interval_depth"].detach()) > 1e-3  # the true maps cost under 1e-5
        losses["interval_depth"].backward()
        # Entry depths are pushed later (the gradient of the loss is negative); rays that miss get none.
        assert deeper.sum() >= 50 and (maps.grad[:, :, 1][deeper] < 0).all()
        assert (maps.grad[:, :, 1][maps[:, :, 0] < 0] == 0).all()
        grads.append(maps.grad[:, :, 1][deeper])
    # However far off, the pull is the same: the depths do not saturate (a sigmoid's would vanish).
    torch.testing.assert_close(grads[1], grads[0])


def test_intervals_need_three_encoder_channels():
    with pytest.raises(PipelineError, match=r"intervals read the encoder's first 3 channels .* has 2"):
        lift_fuser(map_channels=2, intervals=True)


def test_a_pipeline_with_intervals_adds_their_terms_to_its_losses():
    spec = load_pipeline(
        "recon_lift_cpu",
        [
            "data.image_size=32",
            "data.resolution=32",
            "model.fuser.params.resolution=16",
            "model.decoder.params.resolution=32",
            "model.fuser.params.intervals=true",
        ],
    )
    model = build_model(spec)
    out = model(torch.randn(2, 5, 3, 32, 32))
    losses = model.auxiliary_losses(out, torch.cat([ball_grid(32)] * 2))
    sum(losses.values()).backward()
    encoder_grads = [p.grad for p in model.encoder.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in encoder_grads[-2:])
    # Without intervals there is nothing to add.
    plain = build_model(
        load_pipeline(
            "recon_lift_cpu",
            [
                "data.image_size=32",
                "data.resolution=32",
                "model.fuser.params.resolution=16",
                "model.decoder.params.resolution=32",
                "model.fuser.params.intervals=false",
                "model.fuser.params.exits=predicted",
            ],
        )
    )
    assert plain.auxiliary_losses(plain(torch.randn(1, 5, 3, 32, 32)), ball_grid(32)) == {}


def test_training_adds_the_interval_terms_and_logs_them(tiny_data, tmp_path):
    import json

    from recon.core.engine.train import start

    data = [o for o in TINY if o.startswith(("data.", "train.", "eval."))]
    spec = load_pipeline(
        "recon_lift_cpu",
        data
        + [
            "train.epochs=1",
            "model.fuser.params.resolution=8",
            "model.decoder.params.resolution=16",
            "model.fuser.params.intervals=true",
        ],
    )
    start(spec, tiny_data, tmp_path / "run", quiet=True).fit()
    record = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    parts = record["terms"]
    assert {"interval_hit", "interval_depth"} <= set(parts) <= set(record["val_terms"])
    # The logged loss is the pipeline's composite loss plus the fuser's terms (weight 1).
    composite = 0.3 * parts["bce"] + 0.3 * parts["dice"] + 0.2 * parts["focal"] + 0.2 * parts["iou"]
    assert abs(record["loss"] - composite - parts["interval_hit"] - parts["interval_depth"]) < 1e-4


def test_pairs_compare_what_two_views_see_at_each_voxel():
    r = 8
    # Each view's map holds, at every pixel, the grid index along the world axis its columns run on:
    # front, back and top see x there, left and right see y.
    maps = []
    for name in VIEW_NAMES:
        view = VIEWS[name]
        cols = (
            torch.arange(r, dtype=torch.float32)
            if view.col_sign > 0
            else torch.arange(r - 1, -1, -1, dtype=torch.float32)
        )
        maps.append(cols.expand(r, r))
    fuser = lift_fuser(map_channels=1, size=r, resolution=r, fusion=["pairs"])
    assert fuser.out_spec == FeatureSpec("volume", 10, (r,))  # one channel per pair of the five views
    pairs = fuser(torch.stack(maps)[None, :, None], VIEW_NAMES).fused[0]
    i, j, _ = torch.meshgrid(*[torch.arange(r, dtype=torch.float32)] * 3, indexing="ij")
    seen = {name: i if VIEWS[name].col_axis == 0 else j for name in VIEW_NAMES}
    expected = [(seen[a] - seen[b]) ** 2 for n, a in enumerate(VIEW_NAMES) for b in VIEW_NAMES[n + 1 :]]
    torch.testing.assert_close(pairs, torch.stack(expected))
    assert pairs[VIEW_NAMES.index("top") - 1].abs().max() == 0  # front and top agree everywhere


def test_pairs_compare_the_channels_asked_and_serve_the_pipelines_views_only():
    features = torch.randn(1, 5, 6, 8, 8)
    last = lift_fuser(map_channels=6, size=8, resolution=8, fusion=["pairs"], pair_channels=2)
    torch.testing.assert_close(
        last(features, VIEW_NAMES).fused,
        lift_fuser(map_channels=2, size=8, resolution=8, fusion=["pairs"])(features[:, :, 4:], VIEW_NAMES).fused,
    )
    assert not last.any_views and lift_fuser(map_channels=4, fusion=["mean"]).any_views
    with pytest.raises(
        ShapeError,
        match=r"fusion 'pairs' has channels for each pair of the pipeline's views.*\(front, left, right, back, top\), "
        r"got top, front",
    ):
        last(features[:, [4, 0]], ("top", "front"))
    ctx = BuildContext(("front",), 32, 16, FeatureSpec("spatial", 4, (16, 16)))
    with pytest.raises(PipelineError, match="'pairs' compares views two by two, but the pipeline has one view"):
        build_stage("fuser", {"type": "lift", "params": {"fusion": ["pairs"]}}, ctx)
    with pytest.raises(PipelineError, match="'pairs' compares the features past the intervals' 3 channels"):
        lift_fuser(map_channels=3, fusion=["pairs"], intervals=True)
    with pytest.raises(PipelineError, match="pair_channels: 4 channels asked, but .* has 3 past the intervals'"):
        lift_fuser(map_channels=6, fusion=["pairs"], intervals=True, pair_channels=4)


def test_unet2d_appends_the_views_rgb_after_its_maps():
    ctx = BuildContext(VIEW_NAMES, 32, 16)
    encoder = build_stage(
        "encoder",
        {"type": "unet2d", "params": {"channels": [4, 8], "stride": 2, "out_channels": 5, "image": True}},
        ctx,
    )
    assert encoder.out_spec == FeatureSpec("spatial", 8, (16, 16))
    images = torch.randn(2, 5, 3, 32, 32)
    maps = encoder(images)
    torch.testing.assert_close(
        maps[:, :, 5:], torch.nn.functional.avg_pool2d(images.flatten(0, 1), 2).unflatten(0, (2, 5))
    )


@pytest.mark.parametrize("context", [False, True])
def test_unet2d_context_lets_each_views_maps_read_the_others(context):
    ctx = BuildContext(VIEW_NAMES, 16, 16)
    encoder = build_stage(
        "encoder",
        {"type": "unet2d", "params": {"channels": [4, 8], "stride": 2, "out_channels": 3, "context": context}},
        ctx,
    ).eval()
    images = torch.randn(2, 5, 3, 16, 16)
    changed = images.clone()
    changed[:, 4] = torch.randn(2, 3, 16, 16)  # another top view
    with torch.no_grad():
        before, after = encoder(images), encoder(changed)
        # The front's maps move with the top view only with context, and the views stay a set:
        # turned around, each view's maps are the same.
        assert torch.equal(before[:, 0], after[:, 0]) != context
        torch.testing.assert_close(encoder(images.flip(1)), before.flip(1))
        # Any number of views: one view's context is itself.
        assert encoder(images[:, :1]).shape == (2, 1, 3, 8, 8)
