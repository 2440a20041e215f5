"""The command line: help with defaults, --version, --debug anywhere, a closed pipe, every stage,
and what bad input gets (exit code 2 and a message that names the file, key or value)."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

import recon.core
from recon.core import get_registry
from recon.core.cli import CLOSED_PIPE, INTERRUPTED, TERMINATED, build_parser, main
from recon.core.contracts.errors import CheckpointError
from recon.core.engine import train as engine

from support import TINY

# The commands of this package's own modules (data, reconstruct and serve have theirs).
COMMANDS = ("plugins", "validate", "schema", "run", "train", "evaluate", "compare", "bench")


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def _error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return " ".join(err.split())


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--help"])
    assert stop.value.code == 0
    return " ".join(capsys.readouterr().out.split())


# Help, version, --debug, pipes -----------------------------------------------------------


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_has_help_text(command):
    parser = _subcommands(build_parser())[command]
    undocumented = [a.dest for a in parser._actions if not (a.help or "").strip()]
    assert undocumented == []


def test_help_shows_the_defaults(capsys):
    bench = _help(["bench"], capsys)
    assert "(default: enhanced_pix2vox)" in bench and "the median counts (default: 7)" in bench
    assert "--json print the figures as JSON instead of a table" in bench and "(default: False)" not in bench
    train = _help(["train"], capsys)
    assert "train.batch_size is per process (default: 1)" in train and "(default: None)" not in train
    assert "--format {terminal,markdown,csv}" in _help(["compare"], capsys)
    assert "(default: terminal)" in _help(["compare"], capsys)
    assert "wildcard on the name, e.g. '*att*' (default: *)" in _help(["plugins"], capsys)


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out == f"recon {recon.core.__version__}\n"


def test_debug_is_accepted_after_the_subcommand_too(tmp_path, capsys):
    nowhere = str(tmp_path / "nowhere")
    assert main(["train", "--resume", nowhere]) == 2
    for argv in (["--debug", "train", "--resume", nowhere], ["train", "--resume", nowhere, "--debug"]):
        with pytest.raises(CheckpointError, match="does not exist"):
            main(argv)
    assert "--debug" in _help(["data", "check"], capsys)  # nested subcommands have it too


def test_a_closed_output_pipe_ends_quietly():
    read, write = os.pipe()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    proc = subprocess.Popen([sys.executable, "-m", "recon.core.cli", "schema"], stdout=write,
                            stderr=subprocess.PIPE, env=env)
    os.close(write)
    os.close(read)  # the reader goes away before the first line, as `| head -0` would
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == CLOSED_PIPE
    assert err == ""


def test_plugins_stage_takes_every_stage_the_listing_shows(capsys):
    shown = {e.stage for e in get_registry().entries()}
    assert "dataset" in shown
    for stage in shown:
        assert main(["plugins", "--stage", stage]) == 0
        rows = [line.split("│") for line in capsys.readouterr().out.splitlines() if line.startswith("│")]
        stages = {row[2].strip() for row in rows if row[2].strip()} - {"stage"}
        assert stages == {stage}


# Case 5: operating-system errors ---------------------------------------------------------


def _tiny_sets() -> list[str]:
    return [a for s in TINY for a in ("--set", s)]


def test_case_5_an_out_folder_that_cannot_be_made_names_the_path(tmp_path, tiny_data, tiny_run, capsys):
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    train = ["train", "enhanced_pix2vox_cpu", "--data", str(tiny_data), *_tiny_sets()]
    assert _error([*train, "--out", str(file)], capsys) == \
        f"error: {file}: File exists (--debug shows the traceback)"
    assert _error([*train, "--out", str(file / "run")], capsys) == \
        f"error: {file / 'run'}: Not a directory (--debug shows the traceback)"
    assert _error(["evaluate", "--run", str(tiny_run), "--out", str(file / "report")], capsys) == \
        f"error: {file / 'report'}: Not a directory (--debug shows the traceback)"
    with pytest.raises(FileExistsError):
        main([*train, "--out", str(file), "--debug"])


def test_case_5_a_full_disk_during_training_names_the_file_and_says_how_to_go_on(
        tmp_path, tiny_data, capsys, monkeypatch):
    run = tmp_path / "run"

    def full_disk(event, trainer):
        """The first checkpoint (best.pt) is written to /dev/full, which is always full."""
        (run / "checkpoints").mkdir(exist_ok=True)
        if not (run / "checkpoints" / ".best.pt.tmp").is_symlink():
            (run / "checkpoints" / ".best.pt.tmp").symlink_to("/dev/full")

    real_start = engine.start
    monkeypatch.setattr(engine, "start", lambda *a, **k: real_start(*a, **k, callbacks=[full_disk]))
    err = _error(["train", "enhanced_pix2vox_cpu", "--data", str(tiny_data), "--out", str(run), *_tiny_sets()],
                 capsys)
    assert f"the run stopped: once that is fixed, go on with: recon train {run}/pipeline.yaml --out {run}" in err
    assert err.endswith(f"error: {run}/checkpoints/best.pt: No space left on device; free some space on that disk "
                        "and run the command again (--debug shows the traceback)")
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == []  # no temporary file left behind


# Case 8: numbers and names ---------------------------------------------------------------


@pytest.mark.parametrize("override, message", [
    ("train.lr=inf", "train.lr: Input should be a finite number (got 'inf')"),
    ("train.lr=1e400", "train.lr: Input should be a finite number (got '1e400')"),
    ("eval.threshold=1.5", "eval.threshold: a threshold strictly between 0 and 1 is needed, or 'val' (chosen on "
                           "the validation split) (got 1.5)"),
    ("eval.threshold=-3", "eval.threshold: a threshold strictly between 0 and 1 is needed"),
    ("eval.threshold=nan", "eval.threshold: a threshold strictly between 0 and 1 is needed"),
    ("eval.sweep=[nan, 2]", "- eval.sweep.0: Input should be a finite number (got 'nan') "
                            "- eval.sweep.1: Input should be less than 1 (got 2)"),
    ("train.epochs=true", "train.epochs: expected a whole number, not true (got True)"),
    ("model.decoder.params.hidden=true", "- hidden: expected a whole number, not true (got True)"),
    ("data.samples=2.5", "data.samples: Input should be a valid integer (got 2.5)"),
    ("train.seed=-1", "train.seed: Input should be greater than or equal to 0 (got -1)"),
    ("train.grad_clip=.inf", "train.grad_clip: Input should be a finite number (got inf)"),
    ("data.augment.affine.scale=[1.2, 0.8]", "data.augment.affine.scale: a range (low, high) is needed, and 1.2 is "
                                             "above 0.8"),
    ("data.split={train: 0, val: 0, test: 0}", "data.split: the split fractions sum to 0"),
    ("model.decoder.params.dropout=nan", "invalid parameters for decoder 'conv3d'"),
    ("name=../../escaped", "name: a pipeline's name must be a plain, non-empty file name (no '/' or '\\', not '.' "
                           "or '..', no control characters): it names the run folder runs/<name>-<date>-<time> "
                           "(got '../../escaped')"),
    ("name=", "name: a pipeline's name must be a plain, non-empty file name"),
])
def test_case_8_bad_numbers_and_names_are_refused(override, message, capsys):
    err = _error(["validate", "enhanced_pix2vox_cpu", "--set", override], capsys)
    assert err.startswith("error: invalid ") and f"(with --set {override})" in err
    assert message in err


def test_case_8_the_values_that_are_right_still_validate(capsys):
    for override in ("eval.threshold=val", "eval.threshold=0.4", "train.lr=1e-3", "train.seed=0", "name=my run"):
        assert main(["validate", "enhanced_pix2vox_cpu", "--set", override]) == 0, override
    capsys.readouterr()


# Case 12: checkpoints that are not what they claim ---------------------------------------


@pytest.mark.parametrize("payload, missing", [
    ({"format": "recon-checkpoint", "version": 1, "model": {}}, "no 'pipeline' entry (it holds 'format', "
                                                                "'version', 'model')"),
    ({"format": "recon-checkpoint", "version": 1, "pipeline": {"name": "x"}}, "no 'model' entry"),
    ({"format": "recon-checkpoint", "version": 1}, "no 'pipeline' and no 'model' entry"),
])
def test_case_12_a_checkpoint_with_the_marker_but_no_pipeline_or_model_is_refused(tmp_path, payload, missing, capsys):
    path = tmp_path / "marked.pt"
    torch.save(payload, path)
    err = _error(["evaluate", "--checkpoint", str(path)], capsys)
    assert f"error: {path} has recon's checkpoint marker but {missing}" in err
    assert "it is damaged or was not written by recon; a checkpoint needs the pipeline and the model's weights" in err


def test_case_12_a_folder_given_as_the_checkpoint_is_named_so(tiny_run, tmp_path, capsys):
    best, last = tiny_run / "checkpoints" / "best.pt", tiny_run / "checkpoints" / "last.pt"
    expected = (f"error: checkpoint {tiny_run} is a folder, not a checkpoint file; the checkpoints in it: {best}, "
                f"{last} (give the file, e.g. {best}: best.pt holds the weights a run kept)")
    assert _error(["evaluate", "--checkpoint", str(tiny_run)], capsys) == expected
    reconstruct = ["reconstruct", "--checkpoint", str(tiny_run / "checkpoints"), "--views", str(tmp_path / "front.png"),
                   "--out", str(tmp_path / "out")]
    assert _error(reconstruct, capsys).startswith(f"error: checkpoint {tiny_run / 'checkpoints'} is a folder")
    (tmp_path / "empty").mkdir()
    assert _error(["evaluate", "--checkpoint", str(tmp_path / "empty")], capsys) == \
        f"error: checkpoint {tmp_path / 'empty'} is a folder, not a checkpoint file, and holds no checkpoint (*.pt)"


# The package's top ----------------------------------------------------------------------


def test_the_top_of_the_package_gives_the_user_facing_names():
    import recon
    from recon import ReconstructionPipeline, build_model, load_pipeline

    assert ReconstructionPipeline is recon.core.ReconstructionPipeline
    assert (load_pipeline, build_model) == (recon.core.load_pipeline, recon.core.build_model)
    assert set(recon.__all__) <= set(recon.core.__all__) | {"__version__"}
    assert recon.__version__ == recon.core.__version__
    with pytest.raises(AttributeError, match="has no attribute 'MultiViewDataset'"):
        recon.MultiViewDataset  # a plugin's name stays in recon.core only


@pytest.mark.parametrize(("workers", "stop", "code", "said"), [
    (0, signal.SIGTERM, TERMINATED, "stopped (SIGTERM)"), (1, signal.SIGTERM, TERMINATED, "stopped (SIGTERM)"),
    (1, signal.SIGINT, INTERRUPTED, "interrupted\n"),
])
def test_a_stop_request_ends_a_training_run_as_ctrl_c_does(tmp_path, tiny_data, workers, stop, code, said,
                                                       ctrl_c_reaches_the_process):
    # SIGTERM is what `kill`, `timeout` and batch schedulers send, the last to every process of the job
    # (here the whole process group, the data loader's workers too): the run saves and says how to resume.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    run = tmp_path / "run"
    settings = [arg for setting in [*TINY, "train.epochs=1000", f"data.num_workers={workers}"]
                for arg in ("--set", setting)]
    proc = subprocess.Popen([sys.executable, "-m", "recon.core.cli", "train", "enhanced_pix2vox_cpu", "--data",
                             str(tiny_data), "--out", str(run), *settings],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True)
    deadline = time.monotonic() + 300
    while not (run / "checkpoints" / "last.pt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(0.5)  # into the next epoch, where the workers are loading
    os.killpg(proc.pid, stop)
    out, err = (stream.decode() for stream in proc.communicate(timeout=300))
    assert proc.returncode == code, err
    # Saved at the stop, or, stopped inside an optimiser step, with last.pt as it was before that step.
    assert f"Resume with: recon train --resume {run}" in out + err
    assert "interrupted: saved" in out + err or "interrupted during an optimiser step" in out + err
    assert said in err
