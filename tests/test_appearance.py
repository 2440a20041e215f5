"""The appearance vocabulary (data.appearance, docs/shapes.md): the shaded default draws what the generator drew
before appearances existed, byte for byte; every appearance keeps the masks, voxels and points of the same seed
and changes the images; each draws what it says; ``mix`` is deterministic and never draws the held-out look."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from recon.core.config.data import APPEARANCES, MIXED_APPEARANCES, OTHER_BACKGROUND_KINDS, DataSpec, RigSpec
from recon.core.contracts.errors import PipelineError
from recon.core.data.generator import Settings, generate_sample, resolve_spec
from recon.core.data.render import Appearance, lit
from recon.core.data.sources import data_hash

TINY = dict(resolution=16, image_size=16, points=64, seed=7)


def _digest(sample) -> str:
    h = hashlib.sha256()
    for view in sorted(sample.images):
        h.update(np.ascontiguousarray(sample.images[view]).tobytes())
        h.update(np.ascontiguousarray(sample.masks[view]).tobytes())
    h.update(np.ascontiguousarray(sample.voxels).tobytes())
    h.update(np.ascontiguousarray(sample.points).tobytes())
    return h.hexdigest()[:16]


# Computed by the generator as it was before appearances existed (commit 868fb45): images, masks, voxels and points
# of samples 0-7 (one of each of the eight) through the five views, and of samples 0-1 through a sphere rig.
BEFORE_FIVE = ["99589cf2e1ab3845", "c60fdc8df8a9b517", "3b0fbcf1a627a4b6", "a0edd13644187c65", "670c45f6939286f4",
               "e025cf33eb108538", "2a434f3490c0834f", "9fcbf1e848ad08ee"]
BEFORE_SPHERE = ["546ab2724613e5ce", "221aba90226e3b15"]


def test_the_shaded_default_draws_the_bytes_drawn_before_appearances():
    five = Settings.of(DataSpec(**TINY))
    assert [_digest(generate_sample(five, i)) for i in range(8)] == BEFORE_FIVE
    sphere = Settings.of(DataSpec(**TINY, rig=RigSpec(type="sphere", views=3),
                                  views=["sphere_00", "sphere_01", "sphere_02"]))
    assert [_digest(generate_sample(sphere, i)) for i in range(2)] == BEFORE_SPHERE
    # Nor do the default's records or folder name change: no appearance in them.
    assert "appearance" not in five.to_json()
    assert "appearance" not in generate_sample(five, 0).meta
    assert data_hash(DataSpec()) == "4891aab23bb6"  # the folder name before appearances existed
    assert data_hash(DataSpec(appearance="flat")) != data_hash(DataSpec())


@pytest.mark.parametrize("voxelizer", ["exact", "paper"])  # the paper's voxelizer draws from the sample's stream
def test_appearance_changes_the_images_only(voxelizer):
    samples = {name: [generate_sample(Settings.of(DataSpec(**TINY, voxelizer=voxelizer, appearance=name)), i)
                      for i in (0, 4)]
               for name in APPEARANCES + ("mix",)}
    for name, drawn in samples.items():
        for shaded, other in zip(samples["shaded"], drawn):
            assert np.array_equal(shaded.voxels, other.voxels), name
            assert np.array_equal(shaded.points, other.points), name
            for view in shaded.masks:
                assert np.array_equal(shaded.masks[view], other.masks[view]), (name, view)
            if name not in ("shaded", "mix"):  # mix may draw shaded
                assert any(not np.array_equal(shaded.images[v], other.images[v]) for v in shaded.images), name
                assert other.meta["appearance"] == name and other.meta["settings"]["appearance"] == name


def test_each_appearance_is_deterministic_for_a_seed():
    for name in APPEARANCES + ("mix",):
        settings = Settings.of(DataSpec(**TINY, appearance=name))
        first, again = generate_sample(settings, 3), generate_sample(settings, 3)
        assert _digest(first) == _digest(again) and first.meta == again.meta, name
    other_seed = Settings.of(DataSpec(**{**TINY, "seed": 8}, appearance="textured"))
    assert _digest(generate_sample(other_seed, 3)) != _digest(generate_sample(
        Settings.of(DataSpec(**TINY, appearance="textured")), 3))


def test_mix_draws_each_mixed_appearance_and_never_the_held_out_one():
    settings = Settings.of(DataSpec(**TINY, appearance="mix", kinds=["cube"]))
    drawn = [generate_sample(settings, i).meta.get("appearance", "shaded") for i in range(24)]
    assert set(drawn) == set(MIXED_APPEARANCES)
    assert "foreign" not in MIXED_APPEARANCES and "foreign" in APPEARANCES


def _object_pixels(sample, view="front") -> np.ndarray:
    return sample.images[view][sample.masks[view] > 0]


def test_flat_draws_one_colour_and_textured_blends_many():
    flat = generate_sample(Settings.of(DataSpec(**TINY, appearance="flat", kinds=["sphere"])), 0)
    assert len(np.unique(_object_pixels(flat), axis=0)) == 1
    shaded = generate_sample(Settings.of(DataSpec(**TINY, kinds=["sphere"])), 0)
    assert len(np.unique(_object_pixels(shaded), axis=0)) > 5  # lit: a sphere shades from light to dark
    textured = Settings.of(DataSpec(**{**TINY, "image_size": 32}, appearance="textured", kinds=["cube"]))
    patterns = {}
    for i in range(12):
        sample = generate_sample(textured, i)
        patterns[sample.meta["pattern"]] = sample
    assert set(patterns) == {"noise", "marble", "dots"}


def test_foreign_draws_backgrounds_the_generator_never_draws():
    settings = Settings.of(DataSpec(**TINY, appearance="foreign"))
    kinds = {generate_sample(settings, i).meta["background"] for i in range(10)}
    assert kinds and kinds <= set(OTHER_BACKGROUND_KINDS)
    assert len(kinds) > 1


def _studio(lights, specular=0.0) -> Appearance:
    return Appearance(colours=((0.5, 0.6, 0.7), (0.5, 0.6, 0.7)), pattern="plain", pattern_axis=(1.0, 0.0, 0.0),
                      pattern_frequency=4.0, light=(0.0, 0.0, 1.0), ambient=0.05, background="flat", style="studio",
                      lights=lights, specular=specular, shininess=16.0)


def test_studio_light_darkens_what_faces_away_from_every_light_and_adds_highlights():
    lights = (((0.0, 0.0, 1.0), (0.6, 0.6, 0.6)), ((1.0, 0.0, 0.0), (0.4, 0.4, 0.4)))
    local = np.zeros((3, 3))
    normals = np.array([[-1.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # away from both; at each light
    towards_viewer = np.array([0.0, 0.0, -1.0])  # the ray comes down from above: the camera is up +z
    matte, glossy = lit(local, normals, _studio(lights), towards_viewer), lit(local, normals, _studio(lights, 0.5),
                                                                               towards_viewer)
    colour = np.array([0.5, 0.6, 0.7])
    assert np.allclose(matte[0], 0.05 * colour) and np.allclose(glossy[0], 0.05 * colour)  # ambient only
    assert np.allclose(matte[1], (0.05 + 0.6) * colour)
    assert np.allclose(glossy[1] - matte[1], 0.5 * 0.6)  # the top light's highlight, seen head on
    assert np.all(glossy[2] - matte[2] < 0.5 * 0.4)  # the side light's, seen from off its mirror direction


def test_an_unknown_appearance_is_refused_with_the_known_ones():
    with pytest.raises(PipelineError, match=r"data\.appearance: Input should be 'shaded', 'flat'.*'mix'"):
        resolve_spec(None, {"appearance": "glossy"})
