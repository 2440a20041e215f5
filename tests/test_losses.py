"""Losses against hand-computed values and torchvision's focal loss."""

import math

import pytest
import torch
from torchvision.ops import sigmoid_focal_loss

from recon.core import BuildContext, build_loss, build_stage, load_pipeline

CTX = BuildContext(views=("front",), image_size=32, resolution=2)


def loss(name, **params):
    return build_stage("loss", {"type": name, "params": params}, CTX)


# One sample of two voxels: logits 0 and ln 3 (p = 0.5 and 0.75), target 1 and 0.
LOGITS = torch.tensor([[0.0, math.log(3.0)]])
TARGET = torch.tensor([[1.0, 0.0]])


def test_bce_by_hand():
    expected = (-math.log(0.5) - math.log(0.25)) / 2
    assert loss("bce")(LOGITS, TARGET).item() == pytest.approx(expected, rel=1e-6)


def test_dice_by_hand():
    inter, p, g = 0.5, 1.25, 1.0
    assert loss("dice", smooth=0)(LOGITS, TARGET).item() == pytest.approx(1 - 2 * inter / (p + g), rel=1e-6)
    assert loss("dice", smooth=1)(LOGITS, TARGET).item() == pytest.approx(1 - (2 * inter + 1) / (p + g + 1), rel=1e-6)


def test_soft_iou_by_hand():
    inter, p, g = 0.5, 1.25, 1.0
    assert loss("iou", smooth=0)(LOGITS, TARGET).item() == pytest.approx(1 - inter / (p + g - inter), rel=1e-6)


@pytest.mark.parametrize("alpha, gamma", [(0.25, 2.0), (-1, 2.0), (0.5, 0.0), (0.8, 1.5)])
def test_focal_matches_torchvision(alpha, gamma):
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 8, 8, 8, generator=g) * 3
    target = (torch.rand(3, 8, 8, 8, generator=g) > 0.6).float()
    ours = loss("focal", alpha=alpha, gamma=gamma)(logits, target)
    ref = sigmoid_focal_loss(logits, target, alpha=alpha, gamma=gamma, reduction="mean")
    assert ours.item() == pytest.approx(ref.item(), rel=1e-5)


def test_paper_composite_is_the_weighted_sum_of_its_terms():
    spec = load_pipeline("enhanced_pix2vox", ["model.encoder.params.weights=none"])
    composite = build_loss(spec)
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 8, 8, 8, generator=g)
    target = (torch.rand(2, 8, 8, 8, generator=g) > 0.5).float()
    total, terms = composite.breakdown(logits, target)
    parts = {n: loss(n)(logits, target) for n in ("bce", "dice", "focal", "iou")}
    assert set(terms) == set(parts)
    expected = 0.3 * parts["bce"] + 0.3 * parts["dice"] + 0.2 * parts["focal"] + 0.2 * parts["iou"]
    assert total.item() == pytest.approx(expected.item(), rel=1e-6)
    assert composite(logits, target).item() == pytest.approx(total.item())


def test_losses_stay_float32_under_bfloat16_autocast():
    logits = torch.randn(2, 16, 16, 16).bfloat16()
    target = (torch.rand(2, 16, 16, 16) > 0.5).float()
    for name in ("bce", "dice", "focal", "iou"):
        assert loss(name)(logits, target).dtype == torch.float32
