"""The visual_hull pipeline on generated data: the geometry's hull exactly, mirror views, and its
IoU against a plain-numpy computation written from docs/conventions.md alone."""

import numpy as np
import pytest
import torch

from recon.core import build_model, load_pipeline
from recon.core.config.data import SHAPE_KINDS
from recon.core.contracts.geometry import VIEW_NAMES, project_mask, visual_hull
from recon.core.contracts.images import normalize
from recon.core.data.generator import Settings, generate_sample
from recon.core.evaluation.metrics import iou
from recon.plugins.encoders.silhouette import segment

R, SIZE, N = 32, 64, 8


@pytest.fixture(scope="module")
def samples():
    settings = Settings(seed=3, resolution=R, image_size=SIZE, views=VIEW_NAMES, kinds=SHAPE_KINDS, pose="any",
                        points=64, voxelizer="exact")
    return [generate_sample(settings, i) for i in range(N)]


def hull_model(size=SIZE, *overrides):
    return build_model(load_pipeline("visual_hull", [f"data.resolution={R}", f"data.image_size={size}", *overrides]))


def carve(model, masks: dict, views=VIEW_NAMES) -> np.ndarray:
    """The pipeline's occupancy for one sample's masks (any size) in the given views."""
    m = torch.from_numpy(np.stack([masks[v] for v in views]) > 0).float()[None]
    images = torch.zeros(1, len(views), 3, *m.shape[-2:])
    with torch.no_grad():
        logits = model(images, views, masks=m).logits
    return (torch.sigmoid(logits) >= 0.5)[0].numpy()


def test_the_hull_has_no_trainable_parameters():
    assert not any(p.requires_grad for p in hull_model().parameters())


@pytest.mark.parametrize("size", [SIZE, R])
def test_the_pipeline_is_the_geometry_hull_exactly(samples, size):
    model = hull_model(size)
    for s in samples:
        masks = {v: m if size == SIZE else project_mask(s.voxels, v) for v, m in s.masks.items()}
        np.testing.assert_array_equal(carve(model, masks), visual_hull(masks, R), err_msg=s.id)


@pytest.mark.parametrize("left_out", ["front", "back", "left", "right"])
def test_a_mirrored_view_adds_nothing(samples, left_out):
    # Orthographic back/right silhouettes mirror front/left: either one carves the same. The
    # voxels' own projections are exact mirrors; the rendered masks are where their edges agree.
    model = hull_model(R)
    views = tuple(v for v in VIEW_NAMES if v != left_out)
    for s in samples:
        masks = {v: project_mask(s.voxels, v) for v in VIEW_NAMES}
        np.testing.assert_array_equal(carve(model, masks, views), carve(model, masks), err_msg=s.id)
    model = hull_model()
    mirror = {"front": "back", "back": "front", "left": "right", "right": "left"}[left_out]
    rendered = [s for s in samples if np.array_equal(s.masks[left_out] > 0, np.fliplr(s.masks[mirror] > 0))]
    assert len(rendered) >= N // 2
    for s in rendered:
        np.testing.assert_array_equal(carve(model, s.masks, views), carve(model, s.masks), err_msg=s.id)


# Pixel (row, col) of voxel (i, j, k) in each view, read off the table of docs/conventions.md.
PIXEL_OF = {
    "front": lambda i, j, k: (R - 1 - k, i),
    "back": lambda i, j, k: (R - 1 - k, R - 1 - i),
    "left": lambda i, j, k: (R - 1 - k, R - 1 - j),
    "right": lambda i, j, k: (R - 1 - k, j),
    "top": lambda i, j, k: (R - 1 - j, i),
}


def numpy_hull(masks: dict) -> np.ndarray:
    f = SIZE // R  # a grid pixel is object where more than half of its f x f image pixels are
    hull = np.ones((R, R, R), dtype=bool)
    i, j, k = np.indices((R, R, R))
    for view, mask in masks.items():
        coarse = (mask > 0).reshape(R, f, R, f).mean(axis=(1, 3)) > 0.5
        hull &= coarse[PIXEL_OF[view](i, j, k)]
    return hull


def numpy_mean_iou(preds, gts) -> float:
    scores = []
    for p, g in zip(preds, gts):
        union = np.logical_or(p, g).sum()
        scores.append(1.0 if union == 0 else np.logical_and(p, g).sum() / union)
    return float(np.mean(scores))


def test_iou_matches_plain_numpy(samples):
    model = hull_model()
    preds = np.stack([carve(model, s.masks) for s in samples])
    gts = np.stack([s.voxels for s in samples])
    expected = numpy_mean_iou([numpy_hull(s.masks) for s in samples], gts)
    assert abs(float(iou(preds, gts).mean()) - expected) < 1e-6
    assert 0.5 < expected < 1.0  # a hull contains the object, and is larger than it


def test_segmenting_a_flat_background_finds_the_object():
    rgb = torch.empty(3, 32, 32, dtype=torch.uint8)
    rgb[:] = torch.tensor([50, 150, 80], dtype=torch.uint8)[:, None, None]
    truth = torch.zeros(32, 32, dtype=torch.bool)
    truth[8:20, 5:27] = True
    rgb[:, truth] = torch.tensor([230, 25, 130], dtype=torch.uint8)[:, None]
    np.testing.assert_array_equal(segment(normalize(rgb)[None], 0.1)[0].numpy(), truth.numpy())


def test_the_image_source_carves_from_the_images(samples):
    model = hull_model(SIZE, "model.encoder.params.source=image")
    flat = [s for s in samples if s.meta["background"] == "flat"]
    assert flat
    for s in flat:
        images = normalize(torch.from_numpy(np.stack([s.images[v] for v in VIEW_NAMES])).permute(0, 3, 1, 2))
        with torch.no_grad():
            logits = model(images[None], VIEW_NAMES).logits
        pred = (torch.sigmoid(logits) >= 0.5)[0].numpy()
        truth = visual_hull(s.masks, R)
        assert np.logical_and(pred, truth).sum() / np.logical_or(pred, truth).sum() > 0.95, s.id


def test_turned_predictions_of_the_hull_are_the_hull(samples):
    # The hull commutes with every turn of the views, so averaging over the turns changes nothing;
    # a turn's views fed to the wrong cameras, or a grid turned back the wrong way, would.
    from recon.core.run.device import Precision
    from recon.core.run.predict import forward, turned_probabilities

    model, float32 = hull_model(R).eval(), Precision(torch.device("cpu"))
    masks = torch.from_numpy(np.stack([[project_mask(s.voxels, v) for v in VIEW_NAMES] for s in samples[:3]])).float()
    batch = {"images": torch.rand(3, len(VIEW_NAMES), 3, R, R), "masks": masks, "views": VIEW_NAMES}
    with torch.no_grad():
        probs, out = turned_probabilities(lambda b: forward(model, b, float32), batch)
        plain = torch.sigmoid(forward(model, batch, float32).logits)
    torch.testing.assert_close(torch.sigmoid(out.logits), plain)
    torch.testing.assert_close(probs, plain)
    assert (plain >= 0.5).any() and (plain < 0.5).any()
