"""The worked third-party package in examples/: installed with pip, found through its entry point,
its fuser and pipeline used exactly as the built-in ones are."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from recon.core import PipelineError, build_model, get_registry, load_pipeline, reset_registry
from recon.core.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recon-plugin-example"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    target, source = tmp_path_factory.mktemp("site"), tmp_path_factory.mktemp("src") / EXAMPLE.name
    # Built from a copy: pip's build writes build/ and *.egg-info beside the sources, not in the checkout.
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--no-index", "--target", str(target), str(source)], check=True, capture_output=True)
    return target


@pytest.fixture
def with_example(installed, monkeypatch):
    monkeypatch.delenv("RECON_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    monkeypatch.syspath_prepend(str(installed))
    importlib.invalidate_caches()
    reset_registry()
    yield get_registry()
    reset_registry()


def test_the_example_is_found_through_its_entry_point(with_example, capsys):
    entry = with_example["fuser"].get("median")
    assert (entry.source.package, entry.source.version) == ("recon-plugin-example", "0.1.0")
    assert with_example.pipeline("example_median_cpu").source.package == "recon-plugin-example"
    assert main(["plugins", "med*"]) == 0
    assert "recon-plugin-example 0.1.0" in capsys.readouterr().out


def test_the_example_pipeline_builds_and_its_fuser_takes_the_median(with_example):
    spec = load_pipeline("example_median_cpu", ["model.encoder.params.weights=none", "model.decoder.params.hidden=32"])
    assert spec.model.fuser.type == "median" and spec.model.fuser.params == {"trim": 0}
    model = build_model(spec).eval()
    images = torch.randn(2, len(spec.data.views), 3, spec.data.image_size, spec.data.image_size)
    with torch.no_grad():
        features = model.encoder.encode(images)
        fused = model.fuser(features, tuple(spec.data.views)).fused
        logits = model(images).logits
    torch.testing.assert_close(fused, features.median(dim=1).values)
    assert logits.shape == (2,) + (spec.data.resolution,) * 3


def test_the_example_validates_its_parameters(with_example):
    with pytest.raises(PipelineError, match=r"fuser .median. at .*model.fuser.params(.|\n)*trim"):
        load_pipeline("example_median_cpu", ["model.fuser.params.trim=-1"])
