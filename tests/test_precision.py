"""Inference precision (eval.precision): what auto chooses, what stays float32, what bfloat16 changes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from recon.core import build_model, load_pipeline
from recon.core.cli import main
from recon.core.run import device as dev
from recon.core.run.device import inference_precision
from recon.core.run.predict import forward, turned_probabilities

from support import make_checkpoint, tiny_spec

CPU = torch.device("cpu")
# A bfloat16 evaluation of the tiny trained run (6 test samples, 16^3) may move its test IoU by at
# most this much from float32's: a few of its 24576 voxels, each about 1/500 of a sample's IoU.
TINY_IOU_TOLERANCE = 0.02


def _cpu_with(monkeypatch, bfloat16: bool, float16: bool = False) -> None:
    monkeypatch.setattr(torch.cpu, "get_capabilities",
                        lambda: {"avx512_bf16": bfloat16, "amx_bf16": False, "avx512_fp16": float16, "amx_fp16": False})


@pytest.mark.parametrize("native", [True, False])
def test_auto_takes_bfloat16_on_a_cpu_only_where_it_is_native(monkeypatch, native):
    _cpu_with(monkeypatch, bfloat16=native)
    auto = inference_precision("auto", CPU)
    assert auto.dtype == (torch.bfloat16 if native else None)
    assert auto.describe() == (
        "bfloat16 on cpu (eval.precision auto: this CPU has native bfloat16)" if native
        else "float32 on cpu (eval.precision auto: this CPU has no native bfloat16)"
    )
    # Asked for outright, a precision is used on any CPU, with a word where it is emulated.
    asked = inference_precision("bfloat16", CPU)
    assert asked.dtype == torch.bfloat16 and ("emulated" in asked.why) == (not native)
    assert inference_precision("float32", CPU).dtype is None
    assert inference_precision("float16", CPU).record() == {
        "precision": "float16", "asked": "float16", "device": "cpu",
        "why": "this CPU has no native float16: emulated, slower than float32",
    }


@pytest.mark.parametrize("capability, expected", [((8, 0), torch.bfloat16), ((7, 5), torch.float16)])
def test_auto_on_cuda_takes_bfloat16_where_the_gpu_has_it(monkeypatch, capability, expected):
    monkeypatch.setattr(torch.version, "hip", None)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda device=None: capability)
    assert inference_precision("auto", torch.device("cuda")).dtype == expected


def test_inference_precision_is_its_own_setting(monkeypatch):
    _cpu_with(monkeypatch, bfloat16=True)
    spec = tiny_spec("train.amp=true", "train.amp_cpu_bfloat16=false", "eval.precision=float32")
    assert dev.training_precision(spec.train, CPU).dtype is None
    assert inference_precision(spec.eval.precision, CPU).dtype is None
    spec = tiny_spec("train.amp=false", "eval.precision=bfloat16")
    assert dev.training_precision(spec.train, CPU).dtype is None
    assert inference_precision(spec.eval.precision, CPU).dtype == torch.bfloat16
    with pytest.raises(Exception, match="eval.precision"):
        tiny_spec("eval.precision=half")


def _convolution_dtypes(model) -> list[torch.dtype]:
    """The output dtypes of the model's 2D convolutions (the encoder's), as each forward gives them."""
    seen: list[torch.dtype] = []
    for module in model.modules():
        if isinstance(module, torch.nn.Conv2d):
            module.register_forward_hook(lambda module, args, out: seen.append(out.dtype))
    return seen


def test_the_sums_stay_float32_in_a_bfloat16_prediction():
    spec = tiny_spec()
    torch.manual_seed(0)
    model = build_model(spec).eval()
    seen = _convolution_dtypes(model)
    # Logits in bfloat16, as a decoder whose last layer autocast runs gives them (recon's own last
    # Conv3d adds a float32 bias, which promotes its output to float32 already).
    model.decoder.register_forward_hook(lambda module, args, out: out.bfloat16())
    size = spec.data.image_size
    batch = {"images": torch.randn(2, 5, 3, size, size), "views": tuple(spec.data.views)}
    bfloat16 = inference_precision("bfloat16", CPU)
    with torch.inference_mode():
        out = forward(model, batch, bfloat16)
        probs, _ = turned_probabilities(lambda b: forward(model, b, bfloat16), batch)
    assert seen and set(seen) == {torch.bfloat16}  # the model ran in bfloat16 ...
    assert out.logits.dtype == probs.dtype == torch.float32  # ... what evaluation reads of it did not
    # The sigmoid of the bfloat16 logits and the mean of the 8 turns are float32 sums: most of the
    # probabilities fall between bfloat16's values, which they could not if either were bfloat16.
    assert (probs != probs.bfloat16().float()).float().mean() > 0.5
    plain = torch.sigmoid(out.logits)
    assert (plain != plain.bfloat16().float()).float().mean() > 0.5


def test_a_bfloat16_evaluation_stays_near_float32(tiny_run, tiny_data, tmp_path, capsys):
    args = ["evaluate", "--run", str(tiny_run), "--data", str(tiny_data), "--out", str(tmp_path),
            "--precision", "bfloat16", "--against-precision", "float32"]
    assert main(args) == 0
    err = capsys.readouterr().err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["precision"]["precision"] == "bfloat16" and report["settings"]["eval"]["precision"] == "bfloat16"
    assert "in bfloat16 (eval.precision bfloat16" in err and "test split in bfloat16 and float32" in err
    check = report["precision_check"]
    ours, theirs = check["precisions"]["bfloat16"], check["precisions"]["float32"]
    assert ours["iou"] == pytest.approx(report["metrics"]["iou"], abs=1e-12)  # the same pass as the report's
    assert check["iou_difference"] == pytest.approx(ours["iou"] - theirs["iou"])
    assert abs(check["iou_difference"]) <= TINY_IOU_TOLERANCE
    assert check["voxels"] == 6 * 16**3 and check["voxels_differ"] <= 0.01 * check["voxels"]
    assert 0 < check["max_probability_difference"] < 0.1  # bfloat16 moved the probabilities, a little


def test_a_precision_is_not_set_beside_itself(tiny_run, tiny_data, tmp_path, capsys):
    args = ["evaluate", "--run", str(tiny_run), "--data", str(tiny_data), "--out", str(tmp_path),
            "--precision", "float32", "--against-precision", "float32"]
    assert main(args) == 2
    assert "the evaluation itself runs in float32 on cpu" in capsys.readouterr().err
    assert not (tmp_path / "report.json").exists()


def test_reconstruction_runs_in_the_precision_asked_for(tmp_path):
    from recon.core.reconstruct.pipeline import ReconstructionPipeline

    checkpoint = make_checkpoint(tmp_path / "model.pt")
    pipe = ReconstructionPipeline.from_checkpoint(checkpoint, precision="bfloat16")
    seen = _convolution_dtypes(pipe.model)
    images = torch.randn(1, 5, 3, pipe.image_size, pipe.image_size)
    probs, occupancy, weights = pipe.run(images, pipe.trained_views)
    assert pipe.precision.name == "bfloat16" and set(seen) == {torch.bfloat16}
    assert probs.dtype == np.float32 and weights.dtype == np.float32
    assert next(pipe.model.parameters()).dtype == torch.float32  # the weights stay float32
    assert ReconstructionPipeline.from_checkpoint(checkpoint, precision="float32").precision.dtype is None


def test_an_unknown_precision_is_refused_where_the_api_takes_one(tmp_path):
    from recon.core import PipelineError
    from recon.core.reconstruct.pipeline import ReconstructionPipeline

    with pytest.raises(PipelineError, match="'half' is not a precision; use auto, float32, bfloat16, float16"):
        ReconstructionPipeline.from_checkpoint(make_checkpoint(tmp_path / "model.pt"), precision="half")


def test_the_shipped_pipelines_choose_automatically():
    from recon.core.config.builtin_pipelines import recon_pipelines

    for name in recon_pipelines():
        assert load_pipeline(name).eval.precision == "auto", name
