"""`recon data check` finds planted faults; `recon data generate/show` through a small argparse harness."""

from __future__ import annotations

import argparse
import re
import shlex
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.core.cli import main
from recon.core.cli.data import register
from recon.core.contracts.errors import DataError, ReconError
from recon.core.data import check_dataset, generate_dataset
from recon.core.run.datasets import dataset_root, ensure_dataset

from support import TINY, tiny_spec


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return generate_dataset(tmp_path_factory.mktemp("ds") / "d", samples=8, resolution=32, image_size=64,
                            workers=0, progress=False)


@pytest.fixture()
def copy(root, tmp_path):
    return shutil.copytree(root, tmp_path / "d")


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    try:
        return args.func(args)
    except ReconError:
        return 2


def test_a_generated_dataset_is_clean(root):
    assert check_dataset(root) == []


def test_planted_faults_are_found_and_named(copy):
    s = copy / "samples"
    png = s / "000001" / "front.png"
    png.write_bytes(png.read_bytes()[:-40])
    np.save(s / "000002" / "voxels.npy", np.zeros((32, 32, 8), bool))
    cv2.imwrite(str(s / "000003" / "top_mask.png"), np.zeros((20, 20), np.uint8))
    (s / "000004" / "back.png").unlink()
    mask = s / "000005" / "left_mask.png"
    cv2.imwrite(str(mask), np.fliplr(np.roll(cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE), 16, axis=1)))
    problems = check_dataset(copy)
    found = {(p.sample, p.file) for p in problems}
    assert found == {("000001", "front.png"), ("000002", "voxels.npy"), ("000003", "top_mask.png"),
                     ("000004", "back.png"), ("000005", "left_mask.png")}, problems
    text = {(p.sample, p.file): str(p) for p in problems}
    assert "truncated" in text["000001", "front.png"]
    assert "(32, 32, 8)" in text["000002", "voxels.npy"]
    assert "20x20" in text["000003", "top_mask.png"]
    assert "missing" in text["000004", "back.png"]
    assert "disagrees with the projection" in text["000005", "left_mask.png"]


def test_manifest_faults(copy):
    import json

    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["split"]["val"].append(manifest["split"]["train"][0])
    manifest["split"]["test"].append("000099")
    (copy / "manifest.json").write_text(json.dumps(manifest))
    messages = [str(p) for p in check_dataset(copy)]
    assert any("in both the train and the val split" in m for m in messages)
    assert any("000099" in m and "missing" in m for m in messages)


def test_cli_check_exit_codes(root, copy, tmp_path):
    assert run_cli("data", "check", str(root)) == 0
    (copy / "samples" / "000000" / "voxels.npy").unlink()
    assert run_cli("data", "check", str(copy)) == 1
    assert run_cli("data", "check", str(tmp_path / "nowhere")) == 2


def test_cli_generate_and_show(tmp_path):
    out = tmp_path / "g"
    assert run_cli("data", "generate", "--out", str(out), "--samples", "3", "--resolution", "16",
                   "--image-size", "32", "--workers", "0", "--kinds", "torus", "cone", "--pose", "yaw") == 0
    assert sorted(p.name for p in (out / "samples").iterdir()) == ["000000", "000001", "000002"]
    page = tmp_path / "s.html"
    assert run_cli("data", "show", str(out), "1", "--out", str(page)) == 0
    html = page.read_text()
    assert "Mesh3d" in html or "mesh3d" in html
    assert html.count("<img src=\"data:image/png;base64") == 10  # five views and five masks
    assert "cdn.plot.ly" not in html.split("<script")[0]  # plotly.js is embedded, not fetched
    assert run_cli("data", "show", str(out), "7") == 2
    assert run_cli("data", "generate", "--out", str(out), "--resolution", "48") == 2


def test_show_names_a_missing_sample(root):
    from recon.core.evaluation.sample_page import show_sample

    with pytest.raises(DataError, match="sample 000042"):
        show_sample(root, "000042")


# Generating for a pipeline, and the command a mismatch prints ----------------------------------


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_generate_for_a_pipeline_makes_exactly_the_dataset_recon_run_reads(tiny_data, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["data", "generate", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--workers", "0"]) == 0
    root = dataset_root(tiny_spec())  # where `recon run` looks, with no --data
    assert "recon run --pipeline enhanced_pix2vox_cpu` reads it" in capsys.readouterr().out
    assert _files(tmp_path / root) == _files(tiny_data)
    assert ensure_dataset(tiny_spec(), tmp_path / root, progress=False) == tmp_path / root
    assert main(["data", "generate", "--pipeline", "enhanced_pix2vox_cpu", "--samples", "3"]) == 2
    assert "--pipeline takes the dataset's settings from the pipeline's data section, so --samples" in \
        capsys.readouterr().err


def test_a_dataset_that_does_not_fit_is_refused_with_the_command_that_makes_one(tiny_data, tmp_path, capsys):
    other = generate_dataset(tmp_path / "other", samples=2, resolution=32, image_size=32, workers=0, progress=False)
    with pytest.raises(DataError, match="its grids are 32\\^3, the pipeline's data.resolution is 16") as refused:
        ensure_dataset(tiny_spec(), other, progress=False)
    command = str(refused.value).split("to make one that fits: ")[1]
    argv = shlex.split(command.replace("--out DIR", f"--out {tmp_path / 'fits'}"))
    assert argv[:3] == ["recon", "data", "generate"]
    assert main([*argv[1:], "--workers", "0"]) == 0
    assert _files(tmp_path / "fits") == _files(tiny_data)
    ensure_dataset(tiny_spec(), tmp_path / "fits", progress=False)


# The sample page --------------------------------------------------------------------------------


def test_show_writes_its_page_outside_the_dataset_and_says_where(root, tmp_path, capsys):
    before = _files(root)
    assert main(["data", "show", str(root), "3"]) == 0
    printed = capsys.readouterr().out
    page = Path(re.search(r"wrote (\S+\.html)", printed)[1])
    assert page.is_file() and not page.is_relative_to(root) and _files(root) == before
    assert page.read_text().count('<img src="data:image/png;base64') == 10
    page.unlink()


def test_show_replaces_only_a_page_of_its_own(root, tmp_path, capsys):
    page = tmp_path / "page.html"
    assert main(["data", "show", str(root), "1", "--out", str(page)]) == 0
    assert main(["data", "show", str(root), "2", "--out", str(page)]) == 0  # its own page: replaced
    assert "sample 000002" in page.read_text()
    mine = tmp_path / "mine.html"
    mine.write_text("<html>the user's</html>")
    assert main(["data", "show", str(root), "1", "--out", str(mine)]) == 2
    assert f"--out {mine} exists and is not a page recon data show wrote" in capsys.readouterr().err
    assert mine.read_text() == "<html>the user's</html>"
