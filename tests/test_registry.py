"""The plugin registry: built-ins, third-party entry points, broken and duplicate plugins."""

import re

import pytest
import torch

from recon.core import build_model, get_registry, load_pipeline, reset_registry
from recon.core.cli import main
from recon.core.contracts.errors import PipelineError, PluginError
from recon.core.registry.registry import DISABLE_AUTOLOAD_ENV, STRICT_ENV

from support import make_distribution

BUILTINS = {
    "encoder": {"resnet", "timm"},
    "fuser": {"attention", "view_attention", "mean", "max"},
    "decoder": {"conv3d"},
    "loss": {"bce", "dice", "focal", "iou", "composite"},
    "postproc": {"gaussian", "threshold", "closing", "dilation", "fill_holes", "largest_component"},
}


@pytest.fixture(autouse=True)
def fresh_registry():
    reset_registry()
    yield
    reset_registry()


SUM_FUSER = """
    import torch
    from recon.core import FeatureSpec, FusionOutput, Fuser, Params, hookimpl

    class SumParams(Params):
        scale: float = 1.0

    class SumFuser(Fuser):
        name = "sum"
        summary = "sum over views, scaled"
        Params = SumParams
        takes = frozenset({"pooled"})

        def __init__(self, params, ctx):
            super().__init__()
            self.scale = params.scale
            self.out_spec = FeatureSpec("vector", ctx.input.channels)

        def forward(self, features, views):
            b, v = features.shape[:2]
            return FusionOutput(features.sum(1) * self.scale, features.new_ones(b, v))

    @hookimpl
    def recon_stages():
        return [SumFuser]
"""


def test_every_builtin_is_listed(capsys):
    registry = get_registry()
    for stage, names in BUILTINS.items():
        assert names <= set(registry[stage].names()), stage
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    for names in BUILTINS.values():
        for name in names:
            assert name in out


def test_wildcard_listing():
    assert get_registry()["fuser"].names("*att*") == ["attention", "view_attention"]


def test_third_party_fuser_is_found_and_usable(tmp_path, monkeypatch, capsys):
    make_distribution(tmp_path, "recon-extra", "0.3", "recon_extra", SUM_FUSER)
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    entry = get_registry()["fuser"].get("sum")
    assert str(entry.source) == "recon-extra 0.3"

    assert main(["plugins", "--stage", "fuser"]) == 0
    assert "recon-extra" in capsys.readouterr().out

    pipeline = tmp_path / "mine.yaml"
    pipeline.write_text(
        "base: enhanced_pix2vox_cpu\n"
        "data: {image_size: 32, resolution: 16}\n"
        "model:\n  fuser: {type: sum, params: {scale: 0.5}}\n"
        "  decoder: {type: conv3d, params: {resolution: 16, hidden: 32}}\n"
    )
    model = build_model(load_pipeline(pipeline)).eval()
    with torch.no_grad():
        out = model(torch.randn(1, 5, 3, 32, 32))
    assert out.logits.shape == (1, 16, 16, 16)


def test_unknown_name_lists_third_party_source(tmp_path, monkeypatch):
    make_distribution(tmp_path, "recon-extra", "0.3", "recon_extra", SUM_FUSER)
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    with pytest.raises(PipelineError) as e:
        load_pipeline("enhanced_pix2vox", ["model.fuser.type=summ"])
    assert "did you mean 'sum'?" in str(e.value)
    assert "sum (recon-extra 0.3)" in str(e.value)
    assert re.search(r"attention, [a-z_, ]*view_attention \(recon 0\.1\.0\)", str(e.value))


def test_broken_plugin_warns_and_the_rest_loads(tmp_path, monkeypatch):
    make_distribution(
        tmp_path, "recon-broken", "1.0", "recon_broken", "raise ImportError('no module named gru_cuda')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    with pytest.warns(UserWarning, match=r"recon plugin 'recon_broken' from package recon-broken 1.0 failed to load"):
        registry = get_registry()
    assert "attention" in registry["fuser"]

    monkeypatch.setenv(STRICT_ENV, "1")
    reset_registry()
    with pytest.raises(PluginError, match="no module named gru_cuda"):
        get_registry()


def test_autoload_can_be_turned_off(tmp_path, monkeypatch):
    make_distribution(tmp_path, "recon-extra", "0.3", "recon_extra", SUM_FUSER)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv(DISABLE_AUTOLOAD_ENV, "1")
    reset_registry()
    assert "sum" not in get_registry()["fuser"]


def test_duplicate_names_name_both_sources(tmp_path, monkeypatch):
    clash = SUM_FUSER.replace('name = "sum"', 'name = "mean"')
    make_distribution(tmp_path, "recon-clash", "2.0", "recon_clash", clash)
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    with pytest.raises(PluginError) as e:
        get_registry()
    message = str(e.value)
    assert "two fuser plugins are named 'mean'" in message
    assert "recon 0.1.0" in message and "recon-clash 2.0" in message


def test_a_package_contributes_named_pipelines(tmp_path, monkeypatch):
    (tmp_path / "extra.yaml").write_text("base: enhanced_pix2vox_cpu\ntrain: {epochs: 2}\n")
    source = f"""
        from recon.core import hookimpl

        @hookimpl
        def recon_pipelines():
            return {{"extra_pipeline": {str(tmp_path / "extra.yaml")!r}}}
    """
    make_distribution(tmp_path, "recon-pipes", "0.1", "recon_pipes", source)
    monkeypatch.syspath_prepend(str(tmp_path))
    reset_registry()
    spec = load_pipeline("extra_pipeline")
    assert spec.train.epochs == 2 and spec.model.encoder.params["arch"] == "resnet18"
