"""The metrics against independent computations: scikit-learn, brute force, analytic shapes."""

import math

import numpy as np
import pytest
import torch
from sklearn.metrics import classification_report
from sklearn.metrics import confusion_matrix as sk_confusion_matrix

from recon.core.contracts.errors import ShapeError
from recon.core.contracts.grids import exposed_faces, surface_points
from recon.core.evaluation.metrics import (
    MetricAccumulator,
    binarize,
    chamfer_distance,
    classification_scores,
    confusion_matrix,
    fscore,
    iou,
    pooled_iou,
    surface_scores,
)
from recon.core.evaluation.thresholds import choose_threshold, threshold_sweep


def box(res, lo, hi):
    """A bool grid with the voxels lo <= idx < hi (per axis) occupied."""
    g = np.zeros((res,) * 3, dtype=bool)
    g[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    return g


def random_grids(rng, n, res, p=0.3):
    return rng.random((n, res, res, res)) < p


# --- binarisation, IoU ---------------------------------------------------------------------

def test_binarize_is_p_greater_or_equal_t_and_accepts_torch():
    probs = np.array([0.2, 0.5, 0.7])
    assert binarize(probs, 0.5).tolist() == [False, True, True]
    assert binarize(torch.tensor(probs), 0.7).tolist() == [False, False, True]


def test_iou_of_overlapping_boxes():
    a = box(8, (0, 0, 0), (4, 4, 4))  # 64 voxels
    b = box(8, (2, 0, 0), (6, 4, 4))  # 64 voxels, 32 shared
    assert iou(a, b) == pytest.approx([32 / 96])


def test_iou_mean_and_pooled_differ_as_defined():
    big_a, big_b = box(8, (0, 0, 0), (8, 8, 4)), box(8, (0, 0, 0), (8, 8, 8))  # 256 of 512
    small_a, small_b = box(8, (0, 0, 0), (1, 1, 1)), box(8, (1, 0, 0), (2, 1, 1))  # 0 of 2
    pred, gt = np.stack([big_a, small_a]), np.stack([big_b, small_b])
    assert iou(pred, gt) == pytest.approx([0.5, 0.0])
    assert pooled_iou(pred, gt) == pytest.approx(256 / 514)


def test_iou_both_empty_is_one_and_one_empty_is_zero():
    empty, full = np.zeros((4, 4, 4), bool), np.ones((4, 4, 4), bool)
    assert iou(np.stack([empty, empty]), np.stack([empty, full])).tolist() == [1.0, 0.0]


def test_metrics_refuse_probabilities_and_mismatched_shapes():
    with pytest.raises(TypeError, match="binarize"):
        iou(np.full((4, 4, 4), 0.7), np.ones((4, 4, 4), bool))
    with pytest.raises(ShapeError, match="must match"):
        iou(np.ones((4, 4, 4), bool), np.ones((8, 8, 8), bool))
    with pytest.raises(ShapeError, match="cubic|R, R, R"):
        iou(np.ones((2, 4, 4), bool), np.ones((2, 4, 4), bool))


# --- confusion matrix and per-class scores against scikit-learn ----------------------------

def sklearn_report(pred, gt):
    return classification_report(
        gt.ravel().astype(int), pred.ravel().astype(int), labels=[0, 1], output_dict=True, zero_division=0
    )


def assert_scores_match_sklearn(scores, report):
    assert scores["accuracy"] == pytest.approx(report["accuracy"])
    for label, name in (("0", "empty"), ("1", "occupied")):
        for key in ("precision", "recall", "f1"):
            assert scores[name][key] == pytest.approx(report[label][key if key != "f1" else "f1-score"])
        assert scores[name]["support"] == report[label]["support"]
    for avg in ("macro", "weighted"):
        for key in ("precision", "recall", "f1"):
            assert scores[avg][key] == pytest.approx(report[f"{avg} avg"][key if key != "f1" else "f1-score"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_confusion_and_scores_match_sklearn_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    gt = random_grids(rng, 3, 8, p=0.3)
    pred = gt ^ (rng.random(gt.shape) < 0.2)  # ground truth with 20% of the voxels flipped
    cm = confusion_matrix(pred, gt)
    assert cm.tolist() == sk_confusion_matrix(gt.ravel(), pred.ravel(), labels=[False, True]).tolist()
    assert_scores_match_sklearn(classification_scores(cm), sklearn_report(pred, gt))


def test_scores_follow_sklearn_zero_division_when_nothing_is_predicted_occupied():
    gt = box(6, (0, 0, 0), (2, 2, 2))
    pred = np.zeros_like(gt)
    scores = classification_scores(confusion_matrix(pred, gt))
    assert scores["occupied"]["precision"] == 0.0  # 0/0
    assert_scores_match_sklearn(scores, sklearn_report(pred, gt))


# --- surface points, Chamfer, F-Score ------------------------------------------------------

def brute_force_surface(grid):
    """Face centres, found one voxel and one neighbour at a time, in world coordinates."""
    res = grid.shape[0]
    points = []
    for i, j, k in np.argwhere(grid):
        for axis in range(3):
            for step in (-1, 1):
                n = [i, j, k]
                n[axis] += step
                if not (0 <= n[axis] < res) or not grid[tuple(n)]:
                    centre = (np.array([i, j, k]) + 0.5) / res - 0.5
                    centre[axis] += step * 0.5 / res
                    points.append(centre)
    return np.array(points).reshape(-1, 3)


def test_surface_points_are_the_exposed_face_centres():
    rng = np.random.default_rng(3)
    grid = rng.random((7, 7, 7)) < 0.5
    expected = brute_force_surface(grid)
    got = surface_points(grid)
    assert len(got) == len(expected) == len(exposed_faces(grid)[0])
    def half_voxels(points):
        return np.unique(np.rint((points + 0.5) * 14).astype(int), axis=0)

    assert np.array_equal(half_voxels(got), half_voxels(expected))


def test_single_voxel_surface_is_its_six_face_centres():
    grid = box(4, (1, 2, 3), (2, 3, 4))
    centre = (np.array([1, 2, 3]) + 0.5) / 4 - 0.5
    offsets = np.vstack([np.eye(3), -np.eye(3)]) * 0.5 / 4
    assert np.allclose(np.unique(surface_points(grid), axis=0), np.unique(centre + offsets, axis=0))


@pytest.mark.parametrize("seed", [0, 1])
def test_chamfer_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    pred, gt = random_grids(rng, 2, 8, p=0.2), random_grids(rng, 2, 8, p=0.4)
    l1, l2 = chamfer_distance(pred, gt)
    for n in range(2):
        a, b = brute_force_surface(pred[n]), brute_force_surface(gt[n])
        d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
        assert l1[n] == pytest.approx(0.5 * (d.min(1).mean() + d.min(0).mean()))
        assert l2[n] == pytest.approx((d.min(1) ** 2).mean() + (d.min(0) ** 2).mean())


def test_identical_grids_score_perfectly_at_64():
    grid = box(64, (10, 20, 5), (40, 30, 60))
    s = surface_scores(grid, grid)
    assert (s.fscore, s.chamfer_l1, s.chamfer_l2) == (1.0, 0.0, 0.0)


def shifted_box_pair(res=32):
    """A 4 x 3 x 2 box and the same box one voxel further along x."""
    gt = box(res, (5, 6, 7), (9, 9, 9))
    return np.roll(gt, 1, axis=0), gt


def test_fscore_of_a_one_voxel_shift_below_half_and_at_one_voxel():
    pred, gt = shifted_box_pair(32)
    # Distinct face centres are at least sqrt(0.5) voxels apart, so below that only coincident
    # faces match: of the 2*(ab+bc+ca) = 52 faces of the a x b x c = 4 x 3 x 2 box, the y and z
    # faces off the leading column, 2*(a-1)*(b+c) = 30.
    below = surface_scores(pred, gt, tau=0.5 / 32)
    assert below.precision == below.recall == below.fscore == pytest.approx(30 / 52)
    # Every face of the shifted box is exactly one voxel from a face of the original.
    assert surface_scores(pred, gt, tau=1 / 32).fscore == 1.0


def test_fscore_1pct_of_a_half_shifted_pair_follows_its_definition():
    pred, gt = shifted_box_pair(64)
    s = surface_scores(pred, gt)  # tau = 0.01 < one voxel of 1/64
    assert s.fscore == pytest.approx(30 / 52)
    assert fscore(pred, gt, tau=0.02).tolist() == [1.0]  # 0.02 > 1/64


def test_chamfer_of_two_single_voxels_two_voxels_apart():
    res = 16
    pred, gt = box(res, (5, 5, 5), (6, 6, 6)), box(res, (7, 5, 5), (8, 6, 6))
    # From each voxel's six face centres to the other's: the facing x face is 1 voxel away,
    # the far x face 2, the four side faces sqrt(1.5^2 + 0.5^2) (to the other's facing face).
    side = math.sqrt(1.5**2 + 0.5**2)
    s = surface_scores(pred, gt)
    assert s.chamfer_l1 * res == pytest.approx((1 + 2 + 4 * side) / 6)
    assert s.chamfer_l2 * res**2 == pytest.approx(2 * (1 + 4 + 4 * side**2) / 6)
    assert s.fscore == 0.0


def test_surface_scores_empty_grid_conventions():
    empty, grid = np.zeros((8, 8, 8), bool), box(8, (2, 2, 2), (4, 4, 4))
    both = surface_scores(empty, empty)
    assert (both.chamfer_l1, both.chamfer_l2, both.fscore) == (0.0, 0.0, 1.0)
    for pred, gt in ((empty, grid), (grid, empty)):
        one = surface_scores(pred, gt)
        assert math.isnan(one.chamfer_l1) and math.isnan(one.chamfer_l2)
        assert one.fscore == 0.0


# --- the accumulator -------------------------------------------------------------------------

def test_accumulator_matches_the_functions_however_it_is_batched():
    rng = np.random.default_rng(7)
    gt = random_grids(rng, 5, 8, p=0.3)
    pred = gt ^ (rng.random(gt.shape) < 0.1)
    whole, split = MetricAccumulator(), MetricAccumulator()
    whole.update(pred, gt)
    split.update(pred[:2], gt[:2])
    split.update(torch.from_numpy(pred[2:]), torch.from_numpy(gt[2:]))
    a, b = whole.compute(), split.compute()
    assert a == b
    assert a["samples"] == 5 and a["resolution"] == 8
    assert a["iou"] == pytest.approx(iou(pred, gt).mean())
    assert a["iou_pooled"] == pytest.approx(pooled_iou(pred, gt))
    assert a["confusion"] == confusion_matrix(pred, gt).tolist()
    assert all(type(v) is int for row in a["confusion"] for v in row)
    l1, l2 = chamfer_distance(pred, gt)
    assert a["chamfer_l1"] == pytest.approx(l1.mean())
    assert a["chamfer_l1_voxels"] == pytest.approx(l1.mean() * 8)
    assert a["chamfer_l2_voxels"] == pytest.approx(l2.mean() * 64)
    assert a["fscore_1pct"] == pytest.approx(fscore(pred, gt).mean())
    report = sklearn_report(pred, gt)
    assert a["voxel_accuracy"] == pytest.approx(report["accuracy"])
    assert a["f1_occupied"] == pytest.approx(report["1"]["f1-score"])
    assert a["recall_empty"] == pytest.approx(report["0"]["recall"])
    assert a["weighted_precision"] == pytest.approx(report["weighted avg"]["precision"])
    assert a["macro_f1"] == pytest.approx(report["macro avg"]["f1-score"])


def test_accumulator_per_kind_and_per_sample_records():
    perfect = box(8, (1, 1, 1), (5, 5, 5))
    a, b = box(8, (0, 0, 0), (4, 4, 4)), box(8, (2, 0, 0), (6, 4, 4))  # IoU 1/3
    empty = np.zeros_like(perfect)
    acc = MetricAccumulator()
    acc.update(np.stack([perfect, a]), np.stack([perfect, b]), ids=["s0", "s1"], kinds=["cube", "cube"])
    acc.update(np.stack([empty, empty]), np.stack([perfect, empty]), ids=["s2", "s3"], kinds=["sphere", "sphere"])
    out = acc.compute()

    assert out["samples"] == 4
    assert out["iou"] == pytest.approx((1 + 1 / 3 + 0 + 1) / 4)
    assert out["chamfer_undefined"] == 1  # s2: empty prediction of a non-empty object
    cube, sphere = out["per_kind"]["cube"], out["per_kind"]["sphere"]
    assert cube["samples"] == 2 and cube["iou"] == pytest.approx((1 + 1 / 3) / 2)
    assert sphere["samples"] == 2 and sphere["iou"] == pytest.approx(0.5)
    assert sphere["fscore_1pct"] == pytest.approx(0.5)  # 0 (one empty) and 1 (both empty)
    assert sphere["chamfer_l1"] == 0.0  # only s3 (both empty, 0) is defined
    s1_l1 = surface_scores(a, b).chamfer_l1
    assert cube["chamfer_l1"] == pytest.approx(s1_l1 / 2)
    assert out["chamfer_l1"] == pytest.approx((0 + s1_l1 + 0) / 3)  # s2 left out

    records = acc.per_sample
    assert [r["id"] for r in records] == ["s0", "s1", "s2", "s3"]
    assert records[1]["kind"] == "cube" and records[1]["iou"] == pytest.approx(1 / 3)
    assert math.isnan(records[2]["chamfer_l1"]) and records[2]["fscore"] == 0.0


def test_accumulator_default_ids_and_no_kinds():
    acc = MetricAccumulator()
    grid = box(4, (0, 0, 0), (2, 2, 2))
    acc.update(grid, grid)
    acc.update(np.stack([grid, grid]), np.stack([grid, grid]))
    assert [r["id"] for r in acc.per_sample] == [0, 1, 2]
    assert acc.compute()["per_kind"] == {}


def test_accumulator_errors():
    acc = MetricAccumulator()
    with pytest.raises(ValueError, match="no samples"):
        acc.compute()
    acc.update(np.ones((1, 4, 4, 4), bool), np.ones((1, 4, 4, 4), bool))
    with pytest.raises(ShapeError, match="resolution"):
        acc.update(np.ones((1, 8, 8, 8), bool), np.ones((1, 8, 8, 8), bool))
    with pytest.raises(ValueError, match="ids"):
        acc.update(np.ones((2, 4, 4, 4), bool), np.ones((2, 4, 4, 4), bool), ids=["only one"])


# --- thresholds ------------------------------------------------------------------------------

def test_threshold_sweep_and_choice():
    gt = np.stack([box(8, (0, 0, 0), (4, 8, 8)), box(8, (0, 0, 0), (8, 8, 2))])
    # Occupied voxels have probability 0.6, empty ones 0.4 or 0.2 on alternate x slices.
    probs = np.where(gt, 0.6, 0.4)
    probs[:, ::2] = np.where(gt[:, ::2], 0.6, 0.2)
    sweep = threshold_sweep(probs, gt, thresholds=[0.1, 0.3, 0.5, 0.7])
    assert list(sweep) == [0.1, 0.3, 0.5, 0.7]
    assert sweep[0.5] == 1.0 and sweep[0.7] == 0.0
    assert sweep[0.3] == pytest.approx(iou(probs >= 0.3, gt).mean())
    assert sweep[0.3] < 1.0
    assert choose_threshold(sweep) == 0.5


def test_choose_threshold_breaks_ties_towards_one_half():
    assert choose_threshold({0.3: 0.8, 0.45: 0.9, 0.6: 0.9, 0.55: 0.9}) == 0.45
    assert choose_threshold({0.7: 0.9, 0.3: 0.9}) == 0.3
