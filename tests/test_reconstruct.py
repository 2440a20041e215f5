"""Reconstruction from images: it is the model run on the same tensors, every output is written,
fewer views work where the fuser allows, and bad input is refused naming the file."""

import json
import os
import pathlib
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from recon.core import (
    CheckpointError,
    DataError,
    ShapeError,
    build_model,
    build_postproc,
    load_pipeline,
)
from recon.core.bench.reconstruction import benchmark
from recon.core.cli import main
from recon.core.contracts.geometry import VIEW_NAMES
from recon.core.data import layout
from recon.core.data.dataset import MultiViewDataset
from recon.core.evaluation.evaluate import evaluate
from recon.core.outputs.binvox import read_binvox
from recon.core.reconstruct.export import FORMATS, HTML_FILE, write_outputs
from recon.core.reconstruct.pipeline import (
    ReconstructionPipeline,
    samples_in,
    views_from_files,
)
from recon.core.run.checkpoint import save_checkpoint

from support import UNTRAINED, make_checkpoint, make_dataset


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("reconstruct")


@pytest.fixture(scope="module")
def fixed_ckpt(workdir):
    return make_checkpoint(workdir / "fixed.pt")


@pytest.fixture(scope="module")
def any_ckpt(workdir):
    return make_checkpoint(workdir / "any.pt", fuser="view_attention", threshold=0.45)


@pytest.fixture(scope="module")
def dataset(workdir):
    return make_dataset(workdir / "data")


@pytest.fixture(scope="module")
def pipe(fixed_ckpt):
    return ReconstructionPipeline.from_checkpoint(fixed_ckpt)


def sample_dir(dataset, sid="000000") -> Path:
    return dataset / layout.SAMPLES / sid


# Fidelity ---------------------------------------------------------------------------------------

def test_preprocessing_gives_the_training_loaders_tensors(pipe, dataset):
    prepared = pipe.prepare(samples_in(sample_dir(dataset))[0][1])
    item = MultiViewDataset(dataset, "test", image_size=32, load_points=False)[0]
    assert prepared.views == item["views"]
    assert torch.equal(prepared.tensor, item["images"])


def test_matches_the_model_run_directly_on_the_dataset_tensors(pipe, fixed_ckpt, dataset):
    rec = pipe.reconstruct(samples_in(sample_dir(dataset))[0][1])
    # The reference path, built independently: the data wing's reader, ImageNet statistics
    # written out here, and the checkpoint's own model and post-processing.
    sample = layout.read_sample(dataset, "000000", VIEW_NAMES, load_points=False)
    rgb = np.stack([sample.images[v] for v in VIEW_NAMES]).astype(np.float32) / 255.0
    x = (rgb - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]
    images = torch.from_numpy(x.transpose(0, 3, 1, 2).astype(np.float32))[None]
    payload = torch.load(fixed_ckpt, weights_only=True)
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED)
    model = build_model(spec)
    model.load_state_dict(payload["model"])
    with torch.no_grad():
        out = model.eval()(images, VIEW_NAMES)
    probs = torch.sigmoid(out.logits).numpy()
    np.testing.assert_allclose(rec.probabilities, probs[0], atol=1e-6)
    assert (rec.occupancy == build_postproc(spec)(probs, 0.5)[0]).all()
    assert rec.threshold == 0.5  # no stored threshold and eval.threshold 'val': 0.5
    assert list(rec.weights) == list(VIEW_NAMES)
    np.testing.assert_allclose(list(rec.weights.values()), out.weights[0].numpy(), atol=1e-6)
    assert rec.notes == {v: [] for v in VIEW_NAMES}  # 32 px RGB PNGs: used as given


@pytest.mark.parametrize("symmetries", [False, True])
def test_matches_what_recon_evaluate_computed_for_the_samples(pipe, dataset, symmetries):
    spec = pipe.spec.model_copy(update={"eval": pipe.spec.eval.model_copy(update={"symmetries": symmetries})})
    pipe = ReconstructionPipeline(spec, pipe.model, pipe.threshold)
    result = evaluate(pipe.model, spec, dataset, torch.device("cpu"), split="test", threshold=pipe.threshold,
                      keep_predictions=True)
    assert result.report["turns"] == (8 if symmetries else 1)
    for i, (name, views) in enumerate(samples_in(dataset)):
        rec = pipe.reconstruct(views, name)
        assert result.ids[i] == name
        np.testing.assert_allclose(rec.probabilities, result.probabilities[i], atol=1e-3)  # stored as float16
        assert (rec.occupancy == result.occupancy[i]).all()


def test_the_threshold_is_the_one_evaluation_uses(any_ckpt, workdir):
    pipe = ReconstructionPipeline.from_checkpoint(any_ckpt)  # eval.threshold 'val': the stored choice
    assert pipe.threshold == 0.45 and "validation" in pipe.threshold_source
    assert ReconstructionPipeline.from_checkpoint(any_ckpt, threshold=0.2).threshold == 0.2
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED + ["eval.threshold=0.3"])
    declared = save_checkpoint(workdir / "declared.pt", spec=spec, model=build_model(spec), threshold=0.45)
    assert ReconstructionPipeline.from_checkpoint(declared).threshold == 0.3  # a number in the pipeline wins


def test_a_list_is_taken_in_the_trained_order_and_arrays_work(pipe, dataset):
    folder = sample_dir(dataset)
    by_name = pipe.reconstruct({v: folder / f"{v}.png" for v in VIEW_NAMES})
    arrays = [cv2.cvtColor(cv2.imread(str(folder / f"{v}.png")), cv2.COLOR_BGR2RGB) for v in VIEW_NAMES]
    np.testing.assert_allclose(pipe.reconstruct(arrays).probabilities, by_name.probabilities, atol=1e-6)
    with pytest.raises(DataError, match="3 images given in order, but the model was trained on 5 views"):
        pipe.reconstruct(arrays[:3])


def test_odd_sizes_and_greyscale_are_preprocessed_and_said(pipe, dataset, tmp_path):
    folder = sample_dir(dataset)
    for v in VIEW_NAMES:
        shutil.copy(folder / f"{v}.png", tmp_path / f"{v}.png")
    wide = cv2.resize(cv2.imread(str(folder / "front.png")), (90, 40))
    cv2.imwrite(str(tmp_path / "front.png"), cv2.cvtColor(wide, cv2.COLOR_BGR2GRAY))
    rec = pipe.reconstruct(views_from_files(sorted(tmp_path.iterdir())))
    notes = " ".join(rec.notes["front"])
    assert "greyscale" in notes and "90x40 padded to 90x90" in notes and "resized 90x90 to 32x32 (area)" in notes
    assert rec.images["front"].rgb.shape == (32, 32, 3)


# Fewer views ------------------------------------------------------------------------------------

def test_fewer_views_work_where_the_fuser_allows(any_ckpt, dataset):
    folder = sample_dir(dataset)
    pipe = ReconstructionPipeline.from_checkpoint(any_ckpt)
    rec = pipe.reconstruct({v: folder / f"{v}.png" for v in ("top", "front", "left")})
    assert rec.views == ("front", "left", "top")  # the trained order, whatever order they were given in
    assert rec.occupancy.shape == (32,) * 3
    assert sum(rec.weights.values()) == pytest.approx(1.0, abs=1e-5)


def test_fewer_views_are_refused_where_the_fuser_does_not(pipe, dataset, tmp_path):
    for v in ("front", "left", "top"):
        shutil.copy(sample_dir(dataset) / f"{v}.png", tmp_path / f"{v}.png")
    ((name, views),) = samples_in(tmp_path)
    with pytest.raises(
        ShapeError, match=f"{tmp_path.name}: missing view\\(s\\) right, back .*fuser 'attention' serves exactly"
    ):
        pipe.reconstruct(views, name)


def test_views_a_fixed_view_fuser_was_not_trained_on_are_ignored_and_said(dataset, workdir):
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED + ["data.views=[front,left,top]"])
    ckpt = save_checkpoint(workdir / "three.pt", spec=spec, model=build_model(spec))
    rec = ReconstructionPipeline.from_checkpoint(ckpt).reconstruct(samples_in(sample_dir(dataset))[0][1])
    assert rec.views == ("front", "left", "top") and rec.ignored == ("right", "back")


# Outputs ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("mesh", ["blocky", "smooth"])
def test_every_format_is_written(any_ckpt, dataset, tmp_path, mesh):
    pipe = ReconstructionPipeline.from_checkpoint(any_ckpt, threshold=0.45)
    rec = pipe.reconstruct(samples_in(sample_dir(dataset))[0][1])
    assert 0 < rec.occupancy.sum() < rec.occupancy.size  # random weights still give a partial grid here
    files = write_outputs(rec, tmp_path, FORMATS, mesh=mesh)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)
    assert (np.load(tmp_path / "voxels.npy") == rec.occupancy).all()
    assert (read_binvox(tmp_path / "model.binvox").voxels == rec.occupancy).all()
    for ext in ("obj", "ply", "stl"):
        assert (tmp_path / f"model.{ext}").stat().st_size > 100
    page = (tmp_path / HTML_FILE).read_text()
    assert '<script src="http' not in page and "data:image/png;base64," in page  # opens with no network
    assert all(f"<b>{v}</b>" for v in VIEW_NAMES)
    weights = json.loads((tmp_path / "fusion_weights.json").read_text())
    assert weights == pytest.approx(rec.weights)
    assert json.loads((tmp_path / "reconstruction.json").read_text())["threshold"] == 0.45


# Batch mode -------------------------------------------------------------------------------------


def test_batches_give_what_single_samples_give(pipe, dataset):
    samples = samples_in(dataset)
    assert [name for name, _ in samples] == ["000000", "000001", "000002"]
    sizes = []
    batched = list(pipe.reconstruct_many(samples, batch_size=2, on_batch=sizes.append))
    assert sizes == [2, 1]
    for (name, views), rec in zip(samples, batched):
        assert rec.name == name
        np.testing.assert_allclose(rec.probabilities, pipe.reconstruct(views).probabilities, atol=1e-5)


def test_cli_batch_and_single(fixed_ckpt, dataset, tmp_path, capsys):
    assert (
        main(
            [
                "reconstruct",
                "--checkpoint",
                str(fixed_ckpt),
                "--views-dir",
                str(dataset),
                "--out",
                str(tmp_path / "many"),
                "--format",
                "npy,binvox",
                "--batch-size",
                "2",
            ]
        )
        == 0
    )
    assert sorted(json.loads((tmp_path / "many" / "index.json").read_text())) == ["000000", "000001", "000002"]
    assert (tmp_path / "many" / "000002" / "model.binvox").is_file()
    # Five files not named by view: taken in the model's order.
    for i, v in enumerate(VIEW_NAMES):
        shutil.copy(sample_dir(dataset) / f"{v}.png", tmp_path / f"img{i}.png")
    files = [str(tmp_path / f"img{i}.png") for i in range(5)]
    assert (
        main(
            [
                "reconstruct",
                "--checkpoint",
                str(fixed_ckpt),
                "--views",
                *files,
                "--out",
                str(tmp_path / "one"),
                "--threshold",
                "0.45",
                "--mesh",
                "smooth",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "weight" in printed and "p >= 0.45" in printed
    assert (tmp_path / "one" / HTML_FILE).is_file()


def test_benchmark_runs(fixed_ckpt):
    figures = benchmark(fixed_ckpt, repeats=1, batch=2)
    assert set(figures) >= {"end_to_end_s", "encoder_s", "batch_per_sample_s"}
    # Figures only: which is faster is the benchmark's to say, not a test's (a busy machine reorders them).
    assert all(figures[k] > 0 for k in ("end_to_end_s", "encoder_s", "batch_per_sample_s"))


# Bad input, each refused with a message naming the file -----------------------------------------


def five_views(dataset, tmp_path) -> Path:
    for v in VIEW_NAMES:
        shutil.copy(sample_dir(dataset) / f"{v}.png", tmp_path / f"{v}.png")
    return tmp_path


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not pixels at all", "is not an image"),
        (b"", "is empty"),
        ("truncate", "is truncated"),
    ],
)
def test_bad_image_files_are_named(pipe, dataset, tmp_path, content, message):
    folder = five_views(dataset, tmp_path)
    bad = folder / "right.png"
    bad.write_bytes(bad.read_bytes()[:-40] if content == "truncate" else content)
    with pytest.raises(DataError, match=f"{bad}.* {message}"):
        pipe.reconstruct(samples_in(folder)[0][1])


def test_a_duplicate_view_name_is_refused(dataset, tmp_path):
    folder = five_views(dataset, tmp_path)
    shutil.copy(folder / "top.png", folder / "TOP.jpg")
    with pytest.raises(DataError, match="duplicate view name 'top'.*TOP.jpg and top.png"):
        samples_in(folder)
    with pytest.raises(DataError, match="duplicate view name 'top'"):
        views_from_files([folder / "top.png", folder / "front.png", folder / "TOP.jpg"])


def test_a_folder_without_views_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DataError, match=f"{tmp_path} holds no view images"):
        samples_in(tmp_path)


def test_a_file_that_is_not_a_checkpoint_is_refused(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(
        CheckpointError, match=f"{junk} is not a checkpoint: it is neither a torch zip archive nor a pickle"
    ):
        ReconstructionPipeline.from_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(CheckpointError, match=f"{other} is not a recon checkpoint"):
        ReconstructionPipeline.from_checkpoint(other)


class _Exploit:
    """Unpickling this touches a file: the code a malicious checkpoint would run."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


def test_a_pickle_that_runs_code_is_refused_and_not_executed(dataset, tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "recon-checkpoint", "version": 1, "payload": _Exploit(marker)}, evil)
    with pytest.raises(CheckpointError, match=f"{evil} is not a recon checkpoint.*not executed"):
        ReconstructionPipeline.from_checkpoint(evil)
    assert not marker.exists()
    out = tmp_path / "out"
    assert main(["reconstruct", "--checkpoint", str(evil), "--views-dir", str(dataset), "--out", str(out)]) == 2
    assert "not a recon checkpoint" in capsys.readouterr().err
    assert not marker.exists() and not out.exists()
    torch.load(evil, weights_only=False)  # the exploit is real: an unsafe load would have run it
    assert marker.exists()


# What the command line refuses before the model runs --------------------------------------------


def reconstruct_cli(ckpt, views, out, *extra) -> int:
    return main(["reconstruct", "--checkpoint", str(ckpt), "--views", *map(str, views), "--out", str(out), *extra])


def test_case_9_named_and_unnamed_files_mixed_are_refused(fixed_ckpt, pipe, dataset, tmp_path, capsys):
    folder = five_views(dataset, tmp_path)
    for i, v in enumerate(("left", "right", "back")):
        (folder / f"{v}.png").rename(folder / f"{'bcd'[i]}.png")
    mixed = [folder / "top.png", folder / "b.png", folder / "c.png", folder / "d.png", folder / "front.png"]
    assert reconstruct_cli(fixed_ckpt, mixed, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "--views mixes files named by view (top.png, front.png) with others (b.png, c.png, d.png)" in err
    with pytest.raises(DataError, match="top.png names the top view but is given in place 1, the front view's"):
        pipe.reconstruct(mixed)


def test_case_9_the_output_says_which_file_became_which_view(fixed_ckpt, dataset, tmp_path, capsys):
    files = []
    for i, v in enumerate(VIEW_NAMES):
        files.append(shutil.copy(sample_dir(dataset) / f"{v}.png", tmp_path / f"img{i}.png"))
    assert reconstruct_cli(fixed_ckpt, files, tmp_path / "out") == 0
    out = capsys.readouterr().out
    for view, file in zip(VIEW_NAMES, files):
        assert re.search(rf"{view} +<- {re.escape(str(file))}", out), out


@pytest.mark.parametrize("where", ["file", "under a file"])
def test_case_5_an_output_folder_that_cannot_be_one_is_refused_before_the_model_runs(
        fixed_ckpt, dataset, tmp_path, capsys, where):
    file = tmp_path / "taken"
    file.write_text("the user's")
    out = file if where == "file" else file / "out"
    assert reconstruct_cli(fixed_ckpt, [sample_dir(dataset) / f"{v}.png" for v in VIEW_NAMES], out) == 2
    captured = capsys.readouterr()
    said = "is a file" if where == "file" else f"lies under {file}, which is a file"
    assert f"--out {out} {said}; expected a folder" in captured.err
    assert "model from" not in captured.out and file.read_text() == "the user's"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder, so none is unwritable to it")
def test_case_5_an_output_folder_that_is_not_writable_is_refused(fixed_ckpt, dataset, tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert reconstruct_cli(fixed_ckpt, [sample_dir(dataset) / f"{v}.png" for v in VIEW_NAMES], locked / "out") == 2
    assert f"{locked} is not writable" in capsys.readouterr().err


@pytest.mark.parametrize("threshold", ["nan", "1.5", "-3", "0", "1"])
def test_case_8_a_threshold_outside_0_1_is_refused(fixed_ckpt, dataset, tmp_path, capsys, threshold):
    views = [sample_dir(dataset) / f"{v}.png" for v in VIEW_NAMES]
    assert reconstruct_cli(fixed_ckpt, views, tmp_path / "out", "--threshold", threshold) == 2
    assert f"--threshold: threshold {float(threshold)} is not a number in (0, 1)" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_case_12_a_model_with_nan_weights_is_refused_not_reconstructed_empty(dataset, tmp_path, capsys):
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED)
    model = build_model(spec)
    with torch.no_grad():
        next(model.decoder.parameters()).fill_(float("nan"))
    ckpt = save_checkpoint(tmp_path / "diverged.pt", spec=spec, model=model)
    assert reconstruct_cli(ckpt, [sample_dir(dataset) / f"{v}.png" for v in VIEW_NAMES], tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"the model in {ckpt} has NaN or infinite values in 1 weight tensor(s) (first: decoder." in err
    assert not (tmp_path / "out").exists()


def test_files_of_the_users_in_out_are_never_overwritten(fixed_ckpt, dataset, tmp_path, capsys):
    views = [sample_dir(dataset) / f"{v}.png" for v in VIEW_NAMES]
    out = tmp_path / "project"
    out.mkdir()
    (out / "model.obj").write_text("the user's mesh")
    assert reconstruct_cli(fixed_ckpt, views, out) == 2
    captured = capsys.readouterr()
    assert f"{out} holds model.obj, which recon did not write" in captured.err and "model from" not in captured.out
    assert (out / "model.obj").read_text() == "the user's mesh"
    ours = tmp_path / "ours"
    assert reconstruct_cli(fixed_ckpt, views, ours, "--format", "obj") == 0
    assert reconstruct_cli(fixed_ckpt, views, ours) == 0  # its own outputs: replaced
    batch = tmp_path / "batch"
    batch.mkdir()
    (batch / "index.json").write_text('["the list of the user"]')
    argv = ["reconstruct", "--checkpoint", str(fixed_ckpt), "--views-dir", str(dataset), "--out", str(batch)]
    assert main(argv) == 2
    assert f"{batch / 'index.json'} is not an index recon wrote" in capsys.readouterr().err


def test_turns_a_model_cannot_follow_through_its_cameras_are_refused_at_load(workdir):
    from recon.core import PipelineError

    # Views of their own cameras are turned by turning the cameras, which the paper's attention never reads.
    spec = load_pipeline("enhanced_pix2vox_cpu", UNTRAINED + ["eval.symmetries=true", "data.views=[r2n2_00, r2n2_01]"])
    path = save_checkpoint(workdir / "p2v-turns.pt", spec=spec, model=build_model(spec))
    with pytest.raises(PipelineError, match="fuser 'attention' does not read them; set it to false"):
        ReconstructionPipeline.from_checkpoint(path)
