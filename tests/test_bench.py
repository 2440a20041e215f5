"""``recon bench`` runs and reports its figures (no timings are checked: the machine is shared)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import torch

from recon.core import build_model, load_pipeline
from recon.core.cli import main
from recon.core.model.inference import fold_batchnorm, optimise_for_inference

from support import TINY


def test_bench_emits_every_figure_as_json(capsys):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("model_over_encoder", "model_postproc_over_encoder", "throughput_samples_s",
                "peak_memory_inference_mib", "train_step_over_encoder", "optimizer_step_s", "train_samples_s",
                "peak_memory_training_mib", "loader_samples_s", "loader_over_training", "generation_samples_s",
                "folded_batchnorms", "fold_bn_max_abs_diff", "device"):
        assert key in result, key
    assert result["optimised"] and result["folded_batchnorms"] > 0 and result["fold_bn_max_abs_diff"] < 1e-3
    assert not result["fold_undone"] and result["turns"] == 1


def test_bench_times_the_declared_turns(capsys, monkeypatch):
    from recon.core.run import predict as loop

    calls = []
    turned = loop.turned_probabilities
    monkeypatch.setattr(loop, "turned_probabilities", lambda run, batch: calls.append(1) or turned(run, batch))
    sets = [a for s in TINY + ["eval.symmetries=true"] for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--no-train", "--no-data", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["turns"] == 8
    assert len(calls) == 3  # two warm-up calls and one timed


def test_folding_keeps_the_output():
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.ReLU())
    with torch.no_grad():
        net[1].running_mean.uniform_(-1, 1)
        net[1].running_var.uniform_(0.5, 2)
    net.eval()
    x = torch.randn(2, 3, 8, 8)
    before = net(x)
    assert fold_batchnorm(net) == 1 and isinstance(net[1], torch.nn.Identity)
    torch.testing.assert_close(net(x), before, rtol=1e-5, atol=1e-5)


class _NormBeforeConv(torch.nn.Module):
    """A model whose convolution is registered before the batch norm that feeds it: a fold by
    registration order is wrong here. Called as a Reconstructor is."""

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 3, 1)
        self.norm = torch.nn.BatchNorm2d(3)

    def forward(self, images, views, masks=None):
        return SimpleNamespace(logits=self.conv(self.norm(images.flatten(0, 1))))


def _tiny_model():
    spec = load_pipeline("enhanced_pix2vox_cpu", TINY)
    return spec, build_model(spec)


def test_a_fold_that_changes_the_output_is_undone():
    model = _NormBeforeConv()
    with torch.no_grad():
        model.norm.running_mean.uniform_(-2, 2)
        model.norm.running_var.uniform_(0.2, 3)
    images = torch.randn(2, 5, 3, 8, 8)
    done = optimise_for_inference(model, images, ["front"] * 5)
    assert done.undone and done.folded == 0 and done.max_abs_diff > 1e-2
    with torch.inference_mode():
        torch.testing.assert_close(done.model(images, ()).logits, model(images, ()).logits)


def test_optimising_keeps_the_logits_and_leaves_the_model_alone():
    spec, model = _tiny_model()
    with torch.no_grad():
        for bn in model.modules():
            if isinstance(bn, torch.nn.modules.batchnorm._BatchNorm):
                bn.running_mean.uniform_(-1, 1)
                bn.running_var.uniform_(0.5, 2)
    images = torch.randn(2, len(spec.data.views), 3, spec.data.image_size, spec.data.image_size)
    done = optimise_for_inference(model, images, spec.data.views)
    assert done.folded > 0 and not done.undone
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # the original keeps its norms
    with torch.inference_mode():
        torch.testing.assert_close(done.model(images, spec.data.views).logits, model(images, spec.data.views).logits,
                                   rtol=1e-4, atol=1e-4)


def test_bench_times_another_pipeline_on_the_same_sample(capsys):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--no-train", "--no-data", "--against", "visual_hull", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["against"] == "visual_hull" and result["against_s"] > 0
    assert abs(result["against_over_model"] - result["against_s"] / result["against_model_s"]) < 1e-9
    assert result["model_gflops"] > 0 and result["against_gflops"] >= 0


def test_bench_refuses_a_pipeline_that_reads_other_views(capsys):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--set", "data.views=[front,top]",
              "--set", "model.fuser.type=mean", "--repeats", "1", "--batch", "2", "--no-train", "--no-data",
              "--against", "visual_hull"]) == 2
    assert "the two must read the same images" in capsys.readouterr().err
