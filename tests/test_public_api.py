"""recon's public surface: what exists, and that the built-in plugins use nothing else.

The built-in plugins are written as a third party writes one, so they may import from
``recon.core`` only, names of its ``__all__``; and the set of built-in plugins is pinned here, so
one that drops out of registration fails a test instead of silently leaving the contract tests.
"""

from __future__ import annotations

import ast
import importlib
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

import recon.core
from recon.core import get_registry
from recon.core.contracts.stages import STAGE_BASES

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = ROOT / "plugins"

BUILTIN = {
    "dataset": ["folder", "r2n2_shapenet", "synthetic"],
    "encoder": ["pix2vox", "resnet", "silhouette", "timm", "unet2d"],
    "fuser": ["attention", "context_aware", "lift", "max", "mean", "view_attention"],
    "decoder": ["affine", "conv3d", "logit", "refiner", "unet3d"],
    "loss": ["bce", "composite", "dice", "focal", "iou"],
    "postproc": ["closing", "dilation", "fill_holes", "gaussian", "largest_component", "threshold"],
}
BUILTIN_PIPELINES = ["enhanced_pix2vox", "enhanced_pix2vox_cpu", "enhanced_pix2vox_shapenet", "learned_hull_cpu",
                     "pix2vox_a", "pix2vox_f", "recon_lift", "recon_lift_cpu", "recon_lift_general_cpu",
                     "recon_lift_r2n2_cpu", "recon_lift_shapenet", "visual_hull"]


def test_every_builtin_plugin_is_registered_and_no_other():
    registry = get_registry()
    assert list(registry.stages) == list(STAGE_BASES) == list(BUILTIN)
    for stage, names in BUILTIN.items():
        assert [e.name for e in registry.entries(stage) if e.source.package == "recon"] == names, stage
    assert sorted(n for n, p in registry.pipelines.items() if p.source.package == "recon") == BUILTIN_PIPELINES


def test_every_public_name_resolves():
    for name in recon.core.__all__:
        assert getattr(recon.core, name) is not None, name
    assert len(set(recon.core.__all__)) == len(recon.core.__all__)


def deep_imports(path: Path) -> list[str]:
    """The imports of ``path`` that reach past ``recon.core``'s public names, as ``line: statement``."""
    public = set(recon.core.__all__)
    bad = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            bad += [f"{node.lineno}: import {a.name}" for a in node.names
                    if a.name.startswith("recon.") and a.name != "recon.core"]
        elif isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("recon")):
            where = "." * node.level + (node.module or "")
            if where != "recon.core":
                bad.append(f"{node.lineno}: from {where} import {', '.join(a.name for a in node.names)}")
            else:
                bad += [f"{node.lineno}: from recon.core import {a.name} (not in recon.core.__all__)"
                        for a in node.names if a.name not in public]
    return bad


@pytest.mark.parametrize("path", sorted(PLUGINS.rglob("*.py")), ids=lambda p: str(p.relative_to(PLUGINS)))
def test_builtin_plugins_import_only_the_public_api(path):
    assert deep_imports(path) == []


def test_the_guard_sees_a_deep_import(tmp_path):
    plugin = tmp_path / "plugin.py"
    plugin.write_text("from recon.core import Encoder, hookimpl\nfrom recon.core.data.dataset import MultiViewDataset\n"
                      "import recon.core.geometry\nfrom recon.core import layout\nfrom . import sibling\n")
    assert deep_imports(plugin) == [
        "2: from recon.core.data.dataset import MultiViewDataset",
        "3: import recon.core.geometry",
        "4: from recon.core import layout (not in recon.core.__all__)",
        "5: from . import sibling",
    ]


BENCH_SCRIPTS = sorted((ROOT / "bench").glob("*.py"))


@pytest.mark.parametrize("script", BENCH_SCRIPTS, ids=lambda p: p.name)
def test_bench_scripts_import_and_show_help(script, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(script), run_name="__main__")
    assert done.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_cli_modules_are_the_top_floor():
    """No wing imports the command line: each subcommand's module is imported by the CLI alone."""
    for path in (ROOT / "core").rglob("*.py"):
        if "cli" in path.relative_to(ROOT / "core").parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert "cli" not in (node.module or "").split("."), path
    for module in importlib.import_module("recon.core.cli").COMMAND_MODULES:
        assert hasattr(importlib.import_module(module), "register"), module


@pytest.mark.parametrize("script", sorted((ROOT / "bench").glob("*.sh")), ids=lambda p: p.name)
def test_bench_shell_scripts_show_help(script):
    done = subprocess.run(["bash", str(script), "--help"], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and done.stdout.startswith("usage: bash "), done.stderr
