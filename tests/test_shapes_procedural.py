"""The procedural shape families (issue 32): declared ranges, valid SDF bounds, voxels that agree with
their masks, a mix that is deterministic and balanced, and the kinds setting's errors."""

from __future__ import annotations

import filecmp
import json
import re
from dataclasses import replace

import numpy as np
import pytest

from recon.core.cli import main
from recon.core.config.data import KNOWN_KINDS, PROCEDURAL_KINDS, SHAPE_KINDS, DataSpec
from recon.core.data import check_dataset, generate_dataset
from recon.core.data.generator import Settings, manifest_for
from recon.core.data.points import sample_surface, surface_mesh
from recon.core.data.pose import SIZE_RANGE
from recon.core.data.procedural import FAMILIES, MIN_THICKNESS, Procedural, Union
from recon.core.data.shapes import random_shape
from recon.core.data.solids import Ellipsoid

TINY = dict(resolution=32, image_size=32, points=64, workers=0, progress=False)
DRAWS = 150


def test_the_families_are_the_configured_kinds():
    assert tuple(FAMILIES) == PROCEDURAL_KINDS
    assert not set(PROCEDURAL_KINDS) & set(SHAPE_KINDS)
    assert DataSpec().kinds == list(SHAPE_KINDS)  # the eight stay the default


def _values(value) -> list[float]:
    return [float(v) for v in np.ravel(value)]


def strays(shape: Procedural) -> list:
    """The parameters of ``shape`` that its family does not declare, or whose values leave their range."""
    ranges = FAMILIES[shape.kind].ranges
    return [(name, value) for name, value in shape.params.items()
            if name not in ranges or not all(ranges[name][0] - 1e-9 <= v <= ranges[name][1] + 1e-9
                                             for v in _values(value))]


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_params_stay_in_the_declared_ranges(kind):
    for seed in range(DRAWS):
        shape = random_shape(kind, np.random.default_rng([11, seed]))
        assert isinstance(shape, Procedural) and shape.kind == kind
        assert strays(shape) == [], (kind, seed)
        # Largest dimension 1; thick enough for 1.5 voxels at 32^3 in the pose that shrinks it most
        # (its largest rotated extent is at most the bounding box's diagonal).
        assert shape.half_extents.max() == pytest.approx(0.5)
        worst_scale = SIZE_RANGE[0] / (2 * np.linalg.norm(shape.half_extents))
        assert shape.thinnest * worst_scale * 32 >= 1.5, (kind, seed, shape.thinnest)


def test_a_parameter_out_of_range_is_caught():
    """The range test can fail: a recorded value outside its range, or an undeclared one, is found."""
    shape = random_shape("plate", np.random.default_rng(0))
    assert strays(shape) == []
    shape.params["thickness"] = 0.05
    shape.params["colour"] = 1.0
    assert [name for name, _ in strays(shape)] == ["thickness", "colour"]
    assert shape.thinnest >= MIN_THICKNESS


def lipschitz(shape, rng, count=20000, spread=0.05) -> float:
    """The largest |sdf(a) - sdf(b)| / |a - b| over random nearby pairs around the shape."""
    a = rng.uniform(-0.75, 0.75, (count, 3))
    b = a + rng.normal(size=a.shape) * spread
    return float((np.abs(shape.sdf(a) - shape.sdf(b)) / np.linalg.norm(a - b, axis=-1)).max())


def nearest(points: np.ndarray, surface: np.ndarray) -> np.ndarray:
    return np.sqrt(np.min(((points[:, None, :] - surface[None, :, :]) ** 2).sum(-1), axis=1))


@pytest.mark.parametrize("kind", PROCEDURAL_KINDS)
def test_the_sdf_is_a_valid_bound(kind):
    for seed in range(4):
        rng = np.random.default_rng([5, seed])
        shape = random_shape(kind, rng)
        # Lipschitz <= 1 (with the right zero set this makes |sdf| a lower bound of the distance) ...
        assert lipschitz(shape, rng) <= 1.0 + 1e-6, (kind, seed)
        # ... and |sdf| never exceeds the distance to dense points on the surface (projected onto it).
        mesh = surface_mesh(shape)
        surface = sample_surface(shape, mesh, 4000, rng)
        assert np.abs(shape.sdf(surface)).max() < 1e-3
        probes = rng.uniform(-0.6, 0.6, (300, 3))
        assert (np.abs(shape.sdf(probes)) <= nearest(probes, surface) + 1e-6).all(), (kind, seed)
        # The declared bounding box is the true one: nothing inside beyond it, and each face touched
        # (the field within a grid step of 0 somewhere on it: a sharp tip may fall between grid points).
        step = 1 / 64
        axis = np.arange(-0.55, 0.55 + step / 2, step)
        grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1)
        beyond = (np.abs(grid) > shape.half_extents + 1e-9).any(-1)
        assert (shape.sdf(grid[beyond]) > 0).all(), (kind, seed)
        for a in range(3):
            for side in (-1, 1):
                face = grid[0].copy() if a == 0 else grid[:, 0].copy() if a == 1 else grid[:, :, 0].copy()
                face[..., a] = side * shape.half_extents[a]
                assert shape.sdf(face).min() <= step, (kind, seed, a, side)

def test_the_bound_checks_can_fail():
    """A field that overstates the distance (twice a sphere's) is caught by both checks."""
    rng = np.random.default_rng(0)
    sphere = Ellipsoid("sphere", {"radius": 0.5}, np.full(3, 0.5))

    class Twice:
        def sdf(self, p):
            return 2 * sphere.sdf(p)

    assert lipschitz(Twice(), rng) > 1.5
    probes = rng.uniform(-0.6, 0.6, (300, 3))
    surface = sample_surface(sphere, surface_mesh(sphere), 4000, rng)
    assert not (np.abs(Twice().sdf(probes)) <= nearest(probes, surface) + 1e-6).all()


def feet(shape: Procedural, above: float = 0.03, step: float = 1 / 128) -> int:
    """How many separate pieces of ``shape`` cross the plane ``above`` its floor."""
    from scipy import ndimage

    axis = np.arange(-0.55, 0.55 + step / 2, step)
    x, y = np.meshgrid(axis, axis, indexing="ij")
    plane = np.stack([x, y, np.full_like(x, -shape.half_extents[2] + above)], -1)
    return ndimage.label(shape.sdf(plane) < 0)[1]


def test_a_stool_stands_on_its_legs():
    """Near the floor a stool is its legs alone, one piece each; rungs, when drawn, join them higher up."""
    seen = set()
    for seed in range(24):
        shape = random_shape("stool", np.random.default_rng([7, seed]))
        legs, rungs = shape.params["legs"], shape.params["rungs"]
        assert feet(shape) == legs, (seed, shape.params)
        seen.add((shape.params["round"], legs, rungs))
        if rungs:  # at the rungs' height the legs are one piece
            p = shape.params
            scale = 2 * shape.half_extents[2] / p["height"]
            joints = scale * (p["radius"] + p["rung_height"] * (p["height"] - p["thickness"] - p["radius"]))
            assert feet(shape, above=joints) == 1, (seed, p)
    assert {(0, 4), (1, 3), (1, 4)} <= {(r, n) for r, n, _ in seen} and {0, 1} <= {r for *_, r in seen}


def test_the_feet_count_can_fail():
    """A stool with a leg taken away is found one foot short."""
    shape = random_shape("stool", np.random.default_rng([7, 0]))
    body = shape.body  # Moved(Union((seat, *legs, *rungs)))
    shorter = replace(body, part=Union(body.part.parts[:shape.params["legs"]]))  # the seat, all legs but the last
    assert feet(Procedural("stool", shape.params, shape.half_extents, body=shorter)) == shape.params["legs"] - 1


@pytest.fixture(scope="module")
def procedural(tmp_path_factory):
    """Two samples of each family, 32^3 voxels, 32 px views."""
    return generate_dataset(tmp_path_factory.mktemp("proc") / "a", samples=2 * len(PROCEDURAL_KINDS),
                            kinds="procedural", seed=4, **TINY)


def test_each_family_s_voxels_agree_with_its_masks(procedural):
    assert check_dataset(procedural) == []
    kinds = [json.loads(p.read_text())["kind"] for p in sorted(procedural.glob("samples/*/meta.json"))]
    assert sorted(set(kinds)) == sorted(PROCEDURAL_KINDS)


def test_the_check_finds_a_mask_of_another_shape(procedural, tmp_path):
    """The agreement test can fail: a mask taken from another family's sample is found."""
    import shutil

    copy = shutil.copytree(procedural, tmp_path / "c")
    (copy / "samples/000000/front_mask.png").write_bytes((copy / "samples/000006/front_mask.png").read_bytes())
    problems = [str(p) for p in check_dataset(copy)]
    assert any("000000" in p and "front_mask.png" in p and "disagrees" in p for p in problems), problems


def test_the_mix_is_deterministic_for_a_seed(procedural, tmp_path):
    again = generate_dataset(tmp_path / "b", samples=2 * len(PROCEDURAL_KINDS), kinds=["procedural"], seed=4, **TINY)
    files = sorted(p.relative_to(procedural) for p in procedural.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    _, mismatch, errors = filecmp.cmpfiles(procedural, again, [str(f) for f in files], shallow=False)
    assert not mismatch and not errors


def test_the_mix_is_balanced_across_families():
    spec = DataSpec(kinds="procedural", samples=10 * len(PROCEDURAL_KINDS))
    assert spec.kinds == list(PROCEDURAL_KINDS)
    manifest = manifest_for(spec)
    assert manifest["counts"] == {k: 10 for k in PROCEDURAL_KINDS}
    for name, ids in manifest["split"].items():  # stratified: each split holds each family's share
        kinds = [Settings.of(spec).kind_of(int(sid)) for sid in ids]
        share = {"train": 8, "val": 1, "test": 1}[name]
        assert all(kinds.count(k) == share for k in PROCEDURAL_KINDS), (name, kinds)
    # A mix of the eight and the families: the word expands in place, each kind dealt in turn.
    mixed = DataSpec(kinds=["cube", "procedural", "torus"], samples=3 * (len(PROCEDURAL_KINDS) + 2))
    assert mixed.kinds == ["cube", *PROCEDURAL_KINDS, "torus"]
    assert set(manifest_for(mixed)["counts"].values()) == {3}


def test_a_bad_kind_name_is_refused_with_the_known_ones(tmp_path, capsys):
    assert main(["data", "generate", "--out", str(tmp_path / "x"), "--samples", "2", "--kinds", "cube", "cupp"]) == 2
    err = capsys.readouterr().err
    assert "unknown shape kind 'cupp'" in " ".join(err.split())
    assert all(k in err for k in KNOWN_KINDS) and "procedural" in err
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="unknown shape kind 'vase2'"):
        random_shape("vase2", np.random.default_rng(0))


def test_docs_list_every_family_and_its_parameters():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "shapes.md").read_text()
    for name, spec in FAMILIES.items():
        row = next((line for line in text.splitlines() if line.startswith(f"| `{name}` |")), None)
        assert row is not None, name
        for param, (low, high) in spec.ranges.items():
            assert re.search(rf"`{param}` (\([^)]*\) )?{low:g}\.\.{high:g}\b", row), (name, param)
