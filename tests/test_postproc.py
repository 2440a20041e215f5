"""Post-processing steps against scipy.ndimage directly, and the chain's order rules."""

import numpy as np
import pytest
from scipy import ndimage

from recon.core import (
    BuildContext,
    PipelineError,
    PostprocChain,
    build_postproc,
    build_stage,
    load_pipeline,
)

CTX = BuildContext(views=("front",), image_size=32, resolution=16)


def step(name, **params):
    return build_stage("postproc", {"type": name, "params": params}, CTX)


@pytest.fixture
def probs():
    return np.random.default_rng(0).random((3, 16, 16, 16)).astype(np.float32)


def test_gaussian_matches_scipy_per_grid(probs):
    out = step("gaussian", sigma=1.5)(probs, 0.5)
    for g, o in zip(probs, out):
        np.testing.assert_allclose(o, ndimage.gaussian_filter(g, 1.5, mode="constant"), atol=1e-6)


def test_threshold_variants(probs):
    np.testing.assert_array_equal(step("threshold")(probs, 0.3), probs >= 0.3)
    np.testing.assert_array_equal(step("threshold", value=0.7)(probs, 0.3), probs >= 0.7)
    from skimage.filters import threshold_otsu

    otsu = step("threshold", value="otsu")(probs, 0.3)
    for g, o in zip(probs, otsu):
        np.testing.assert_array_equal(o, g >= threshold_otsu(g))


@pytest.mark.parametrize("connectivity", [1, 2, 3])
@pytest.mark.parametrize("iterations", [1, 2])
@pytest.mark.parametrize("name, ref", [
    ("closing", ndimage.binary_closing),
    ("dilation", ndimage.binary_dilation),
])
def test_morphology_matches_scipy(probs, name, ref, iterations, connectivity):
    # Random voxels reach every face of the grid, where the border rule shows.
    occ = probs > 0.7
    out = step(name, iterations=iterations, connectivity=connectivity)(occ, 0.5)
    s = ndimage.generate_binary_structure(3, connectivity)
    for g, o in zip(occ, out):
        np.testing.assert_array_equal(o, ref(g, s, iterations=iterations))


def test_fill_holes_and_largest_component():
    g = np.zeros((1, 16, 16, 16), bool)
    g[0, 2:9, 2:9, 2:9] = True
    g[0, 5, 5, 5] = False  # a cavity
    g[0, 12:14, 12:14, 12:14] = True  # a small second component
    filled = step("fill_holes")(g, 0.5)
    np.testing.assert_array_equal(filled[0], ndimage.binary_fill_holes(g[0]))
    assert filled[0, 5, 5, 5]
    largest = step("largest_component")(g, 0.5)
    assert largest[0, 2:9, 2:9, 2:9].sum() == 7**3 - 1 and not largest[0, 12:14, 12:14, 12:14].any()


def test_the_reference_chain_in_order(probs):
    spec = load_pipeline("enhanced_pix2vox", ["model.encoder.params.weights=none"])
    chain = build_postproc(spec)
    s = ndimage.generate_binary_structure(3, 1)
    expected = [
        ndimage.binary_dilation(ndimage.binary_closing(ndimage.gaussian_filter(g, 1.0, mode="constant") >= 0.4, s), s)
        for g in probs
    ]
    np.testing.assert_array_equal(chain(probs, 0.4), np.stack(expected))


def test_chain_without_threshold_binarises_at_the_declared_one(probs):
    np.testing.assert_array_equal(PostprocChain([])(probs, 0.6), probs >= 0.6)


def test_morphology_before_threshold_is_refused():
    with pytest.raises(PipelineError, match="postproc.0 'closing' takes occupancy, but the chain holds probabilities"):
        PostprocChain([step("closing"), step("threshold")])
