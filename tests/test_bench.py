"""``recon bench`` runs and reports its figures (no timings are checked: the machine is shared)."""

from __future__ import annotations

import json

import torch

from recon.core.bench import fold_batchnorm
from recon.core.cli import main

from test_train_support import TINY


def test_bench_emits_every_figure_as_json(capsys):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--fold-bn", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("model_over_encoder", "model_postproc_over_encoder", "throughput_samples_s",
                "peak_memory_inference_mib", "train_step_over_encoder", "train_samples_s",
                "peak_memory_training_mib", "loader_samples_s", "loader_over_training", "generation_samples_s",
                "folded_batchnorms", "fold_bn_max_abs_diff", "device"):
        assert key in result, key
    assert result["folded_batchnorms"] > 0 and result["fold_bn_max_abs_diff"] < 1e-3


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
