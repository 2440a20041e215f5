"""``recon bench`` runs and reports its figures (no timings are checked: the machine is shared)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from recon.core import build_model, load_pipeline
from recon.core.cli import main
from recon.core.model.inference import fold_batchnorm, optimise_for_inference

from support import TINY

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def small_peak(monkeypatch):
    """The machine's peak measured on one small product and copy: the figures' plumbing, not the machine."""
    from recon.core.bench import roofline

    monkeypatch.setattr(roofline, "LARGEST", {"cpu": roofline.SMALLEST})
    monkeypatch.setattr(roofline, "COPY_MIB", {"cpu": 4})


def test_bench_emits_every_figure_as_json(capsys, small_peak):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("model_over_encoder", "model_postproc_over_encoder", "throughput_samples_s",
                "peak_memory_inference_mib", "train_step_over_encoder", "optimizer_step_s", "train_samples_s",
                "peak_memory_training_mib", "loader_samples_s", "loader_over_training", "generation_samples_s",
                "folded_batchnorms", "fold_bn_max_abs_diff", "device", "precision", "train_precision",
                "precisions", "reduced_speedup", "roofline"):
        assert key in result, key
    assert result["optimised"] and result["folded_batchnorms"] > 0 and result["fold_bn_max_abs_diff"] < 1e-3
    assert not result["fold_undone"] and result["turns"] == 1


def test_bench_times_both_precisions_against_the_machines_peak(capsys, small_peak):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--no-train", "--no-data", "--precision", "bfloat16", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["precision"]["precision"] == "bfloat16" and result["second_precision"]["precision"] == "float32"
    times, speedup, roof = result["precisions"], result["reduced_speedup"], result["roofline"]
    assert times["bfloat16"]["model_s"] == result["model_s"]  # the headline figures are the chosen precision's
    assert speedup["precision"] == "bfloat16"
    assert speedup["one_sample"] == pytest.approx(times["float32"]["model_s"] / times["bfloat16"]["model_s"])
    assert speedup["batch"] == pytest.approx(times["float32"]["batch_model_s"] / times["bfloat16"]["batch_model_s"])
    assert 0 < roof["encoder_gflop"] < roof["model_gflop"]
    for name in ("float32", "bfloat16"):
        peak = roof["peak"][name]
        assert peak["peak_gflop_s"] == max(peak["matmul_gflop_s"], peak["conv_gflop_s"]) > 0 and peak["copy_gb_s"] > 0
        done = roof["achieved"][name]
        # Each fraction is that precision's own time against that precision's own peak.
        assert done["model_one_sample"] == pytest.approx(roof["model_gflop"] / times[name]["model_s"]
                                                         / peak["peak_gflop_s"])
        assert done["encoder_batch"] == pytest.approx(2 * roof["encoder_gflop"] / times[name]["batch_encoder_s"]
                                                      / peak["peak_gflop_s"])


def test_the_flop_count_is_the_arithmetic_of_the_products():
    from recon.core.bench.roofline import flops

    linear, conv = torch.nn.Linear(64, 32), torch.nn.Conv2d(3, 8, 3, padding=1)
    assert flops(lambda: linear(torch.randn(5, 64))) == 2 * 5 * 64 * 32
    assert flops(lambda: conv(torch.randn(1, 3, 10, 10))) == 2 * 8 * 3 * 9 * 10 * 10


def test_bench_times_the_declared_turns(capsys, monkeypatch, small_peak):
    from recon.core.run import predict as loop

    calls = []
    turned = loop.turned_probabilities
    monkeypatch.setattr(loop, "turned_probabilities", lambda run, batch: calls.append(1) or turned(run, batch))
    sets = [a for s in TINY + ["eval.symmetries=true"] for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--batch", "2",
                 "--no-train", "--no-data", "--precision", "float32", "--no-second-precision", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["turns"] == 8
    assert len(calls) == 3  # two warm-up calls and one timed
    assert list(result["precisions"]) == list(result["roofline"]["peak"]) == ["float32"]
    assert "reduced_speedup" not in result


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


def test_a_resolution_sweep_grows_the_grid_and_says_why_a_point_is_not_run(capsys):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1",
                 "--sweep", "resolution=16,32,24", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    points = {p["resolution"]: p for p in result["points"]}
    assert result["axis"] == "resolution" and list(points) == [16, 32, 24]
    assert points[16]["output_resolution"] == 16 and points[32]["output_resolution"] == 32
    assert points[32]["gflop"] > points[16]["gflop"] > 0 and points[32]["model_s"] > 0
    assert points[16]["peak_memory_mib"] > 0
    assert "16, 32, 64 or 128" in points[24]["error"]


def test_a_resolution_sweep_keeps_the_pipelines_ratios():
    from recon.core.bench.sweep import resolution_overrides

    assert resolution_overrides(load_pipeline("recon_lift_cpu"), 128) == [
        "data.resolution=128", "model.fuser.params.resolution=64", "model.decoder.params.resolution=128"]
    assert resolution_overrides(load_pipeline("enhanced_pix2vox"), 32) == [
        "data.resolution=32", "model.decoder.params.resolution=32"]


def test_a_views_sweep_takes_the_table_or_a_rigs_views():
    from recon.core import PipelineError
    from recon.core.bench.sweep import views_overrides

    hull = load_pipeline("learned_hull_cpu")
    assert views_overrides(hull, 3) == ["data.views=[front, left, right]"]
    with pytest.raises(PipelineError, match="at most 5 views"):
        views_overrides(hull, 6)
    rig = load_pipeline("recon_lift_r2n2_cpu")
    sets = views_overrides(rig, 30)
    assert sets[:3] == ["data.train_views=null", "data.val_views=null", "data.rig.views=30"]
    assert load_pipeline("recon_lift_r2n2_cpu", sets).data.views == [f"r2n2_{i:02d}" for i in range(30)]
    assert load_pipeline("recon_lift_r2n2_cpu", views_overrides(rig, 2)).data.views == ["r2n2_00", "r2n2_01"]
    # A dataset's own views (R2N2's renderings): the r2n2 rig's names, whose cameras bench reads.
    shapenet = load_pipeline("enhanced_pix2vox_shapenet")
    assert views_overrides(shapenet, 12) == [f"data.views=[{', '.join(f'r2n2_{i:02d}' for i in range(12))}]"]


def test_a_views_sweep_times_a_fuser_of_any_views(capsys):
    sets = [a for s in TINY + ["model.fuser.type=mean"] for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1",
                 "--sweep", "views=1,5,6"]) == 0
    out = capsys.readouterr().out
    assert "recon bench --sweep views" in out and "not run at views 6:" in out and "at most 5 views" in out


@pytest.mark.parametrize("sweep, message", [
    ("views=1,2", "serves only the 5 views it is built for"),
    ("depth=1,2", "AXIS one of resolution, views"),
    ("views=1,two", "whole numbers from 1"),
])
def test_a_sweep_that_cannot_run_is_refused(capsys, sweep, message):
    sets = [a for s in TINY for a in ("--set", s)]
    assert main(["bench", "--pipeline", "enhanced_pix2vox_cpu", *sets, "--repeats", "1", "--sweep", sweep]) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("fraction, noted", [(0.85, False), (8.4, True)])
def test_a_fraction_above_the_measured_peak_is_said_to_be_no_roofline(fraction, noted):
    from recon.core.bench.tables import _roofline_rows

    peak = {"matmul_side": 256, "conv_side": 256, "matmul_gflop_s": 1.3, "conv_gflop_s": 1.3, "copy_gb_s": 18.0,
            "ridge_flop_per_byte": 0.07}
    done = dict.fromkeys(("model_one_sample", "model_batch", "encoder_one_sample", "encoder_batch"), fraction)
    rows = _roofline_rows({"roofline": {"model_gflop": 1.0, "encoder_gflop": 1.0, "peak": {"bfloat16": peak},
                                        "achieved": {"bfloat16": done}}})
    assert any("this is no roofline" in value for _, value in rows) == noted


def test_the_generalisation_table_sets_each_kind_beside_the_hull(tmp_path, capsys, monkeypatch):
    import runpy

    def report(folder, model, hull, per_kind):
        (tmp_path / folder).mkdir()
        path = tmp_path / folder / "report.json"
        path.write_text(json.dumps({"dataset": "D", "metrics": {"iou": model}, "hull": {
            "iou": hull, "per_kind": {k: {"model": m, "hull": h} for k, (m, h) in per_kind.items()}}}))
        return str(path)

    paths = [report("own", 0.8, 0.7, {"cube": (0.9, 0.7), "torus": (0.7, 0.75)}),
             report("second", 0.6, 0.5, {"cup": (0.6, 0.5)})]
    script = str(ROOT / "bench" / "generalisation_table.py")
    monkeypatch.setattr("sys.argv", [script, *paths])
    runpy.run_path(script, run_name="__main__")
    lines = capsys.readouterr().out.splitlines()
    assert lines[2:] == ["| own | all | 0.800 | 0.700 | +0.100 |", "| own | cube | 0.900 | 0.700 | +0.200 |",
                         "| own | torus | 0.700 | 0.750 | -0.050 |", "| own | lowest lead: torus | | | -0.050 |",
                         "| second | all | 0.600 | 0.500 | +0.100 |", "| second | cup | 0.600 | 0.500 | +0.100 |",
                         "| second | lowest lead: cup | | | +0.100 |"]
    # A dataset without kinds: the whole set's row alone.
    (tmp_path / "own" / "report.json").write_text(json.dumps({"dataset": "D", "metrics": {"iou": 0.8},
                                                              "hull": {"iou": 0.7}}))
    monkeypatch.setattr("sys.argv", [script, paths[0]])
    runpy.run_path(script, run_name="__main__")
    assert capsys.readouterr().out.splitlines()[2:] == ["| own | all | 0.800 | 0.700 | +0.100 |"]
    (tmp_path / "second" / "report.json").write_text(json.dumps({"dataset": "D", "metrics": {},
                                                                 "hull": {"iou": 0.7}}))
    (tmp_path / "own" / "report.json").write_text(json.dumps({"dataset": "D", "metrics": {"iou": 0.8}}))
    for bad, message in ((paths[0], "has no hull beside the model: evaluate with --against-hull"),
                         (paths[1], "is not a report of `recon evaluate --against-hull`: KeyError 'iou'"),
                         (str(tmp_path / "absent.json"),
                          "does not exist; expected a report of `recon evaluate --against-hull`")):
        monkeypatch.setattr("sys.argv", [script, bad])
        with pytest.raises(SystemExit) as done:
            runpy.run_path(script, run_name="__main__")
        assert done.value.code == 2 and message in capsys.readouterr().err


def test_per_views_sets_runs_side_by_side_by_number_of_views(tmp_path, capsys, monkeypatch):
    import runpy

    def run(folder, ious):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "report.json").write_text(json.dumps({"pipeline": folder, "per_views": {
            str(k): {"views": [f"v{i}" for i in range(k)], "iou": v} for k, v in ious.items()}}))
        return str(tmp_path / folder)

    lift, hull = run("lift", {1: 0.5, 2: 0.6, 3: 0.7}), run("hull", {1: 0.3, 3: 0.75})
    script = str(ROOT / "bench" / "per_views.py")
    monkeypatch.setattr("sys.argv", [script, lift, hull, "--views", "1,2,3", "--against", hull])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(script, run_name="__main__")
    assert done.value.code == 0
    assert capsys.readouterr().out.splitlines() == [
        "| views | lift | hull |", "|---|---|---|", "| 1 | 0.500 (+0.200) | 0.300 (+0.000) |",
        "| 2 | 0.600 | - |", "| 3 | 0.700 (-0.050) | 0.750 (+0.000) |"]
    (tmp_path / "longer").mkdir()  # a second run of the same pipeline
    (tmp_path / "longer" / "report.json").write_text((tmp_path / "lift" / "report.json").read_text())
    monkeypatch.setattr("sys.argv", [script, lift, str(tmp_path / "longer" / "report.json"), hull])
    with pytest.raises(SystemExit):
        runpy.run_path(script, run_name="__main__")
    assert capsys.readouterr().out.splitlines()[0] == "| views | lift (lift) | lift (longer) | hull |"
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "report.json").write_text(json.dumps({"metrics": {"iou": 0.5}}))
    for bad, message in (([str(tmp_path / "unevaluated")], "has no report: evaluate the run first"),
                         ([str(tmp_path / "old")], "is not a report of `recon evaluate`: KeyError 'per_views'"),
                         (["--views", "1,x"], "--views 1,x: give numbers of views from 1 to 3"),
                         (["--views", "4"], "--views 4: give numbers of views from 1 to 3")):
        monkeypatch.setattr("sys.argv", [script, lift, *bad])
        with pytest.raises(SystemExit) as done:
            runpy.run_path(script, run_name="__main__")
        assert done.value.code == 2 and message in capsys.readouterr().err


def test_with_hull_misses_copies_a_runs_weights_under_another_cap(tmp_path, capsys, monkeypatch):
    import runpy

    from recon.core.run.checkpoint import load_model, save_checkpoint

    def run(name, pipeline):
        spec = load_pipeline(pipeline)
        model = build_model(spec)
        save_checkpoint(tmp_path / name / "checkpoints" / "best.pt", spec=spec, model=model, threshold=0.3)
        return str(tmp_path / name), model

    lift, model = run("lift", "recon_lift_r2n2_cpu")
    script = str(ROOT / "bench" / "with_hull_misses.py")

    def call(*args):
        monkeypatch.setattr("sys.argv", [script, *args])
        with pytest.raises(SystemExit) as done:
            runpy.run_path(script, run_name="__main__")
        return done.value.code, capsys.readouterr()

    assert call(lift, "2", str(tmp_path / "wide"))[0] == 0
    spec, copy, payload = load_model(tmp_path / "wide" / "checkpoints" / "best.pt")
    assert (copy.fuser.hull_misses, spec.model.fuser.params["hull_misses"], payload["threshold"]) == (2, 2, 0.3)
    for name, value in model.state_dict().items():
        assert torch.equal(value, copy.state_dict()[name]), name
    assert load_model(tmp_path / "lift" / "checkpoints" / "best.pt")[1].fuser.hull_misses == 0  # left as it was
    p2v = run("p2v", "enhanced_pix2vox_cpu")[0]
    for args, message in (((lift, "1", str(tmp_path / "wide")), "best.pt exists: give a new OUT"),
                          ((lift, "-1", str(tmp_path / "bad")), "hull_misses: Input should be greater than or equal"),
                          ((p2v, "1", str(tmp_path / "bad")), "fuser is not lift with inside_hull")):
        code, out = call(*args)
        assert code == 2 and message in out.err
    assert not (tmp_path / "bad").exists()


def test_recalibrate_bn_measures_the_statistics_anew_and_keeps_the_weights(tmp_path, capsys, monkeypatch,
                                                                          tiny_run, tiny_data):
    import runpy

    from recon.core.run.checkpoint import load_model

    script = str(ROOT / "bench" / "recalibrate_bn.py")

    def call(*args):
        monkeypatch.setattr("sys.argv", [script, *map(str, args)])
        with pytest.raises(SystemExit) as done:
            runpy.run_path(script, run_name="__main__")
        return done.value.code, capsys.readouterr()

    assert call(tiny_run, tiny_data, 2, tmp_path / "a")[0] == 0
    assert call(tiny_run, tiny_data, 2, tmp_path / "b")[0] == 0
    spec, before, _ = load_model(tiny_run / "checkpoints" / "best.pt")
    _, after, payload = load_model(tmp_path / "a" / "checkpoints" / "best.pt")
    old, new = before.state_dict(), after.state_dict()
    again = load_model(tmp_path / "b" / "checkpoints" / "best.pt")[1].state_dict()
    moved = [k for k in old if k.endswith("running_mean") and not torch.equal(old[k], new[k])]
    assert moved and all(torch.equal(new[k], again[k]) for k in new)  # new statistics, the same for the same call
    assert all(torch.equal(old[k], new[k]) for k in dict(before.named_parameters()))
    assert {int(v) for k, v in new.items() if k.endswith("num_batches_tracked")} == {2}
    assert payload["threshold"] in spec.eval.sweep and payload["threshold_source"] == "val"
    assert all(m.momentum == 0.1 for m in after.modules() if isinstance(m, torch.nn.BatchNorm2d))
    for args, message in (((tiny_run, tiny_data, 1, tmp_path / "a"), "best.pt exists: give a new OUT"),
                          ((tiny_run, tiny_data, 0, tmp_path / "bad"), "batches must be at least 1"),
                          ((tiny_run, tmp_path / "none", 1, tmp_path / "bad"), str(tmp_path / "none"))):
        code, out = call(*args)
        assert code == 2 and message in out.err, out.err
    assert not (tmp_path / "bad").exists()


@pytest.fixture(scope="module")
def rig_run(tmp_path_factory) -> tuple[Path, Path]:
    """A random-weights recon_lift_r2n2_cpu run folder at tiny sizes, and a dataset of its rig (4 samples)."""
    from recon.core import generate_dataset
    from recon.core.run.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("rig-run")
    spec = load_pipeline("recon_lift_r2n2_cpu", RIG_TINY)
    generate_dataset(root / "D", spec.data, progress=False, workers=1)
    torch.manual_seed(0)
    save_checkpoint(root / "run" / "checkpoints" / "best.pt", spec=spec, model=build_model(spec), threshold=0.4)
    return root / "run", root / "D"


RIG_TINY = ["data.image_size=32", "data.resolution=16", "data.samples=4", "data.points=16", "data.num_workers=0",
            "data.split={train: 0.5, val: 0.25, test: 0.25}", "data.rig={type: r2n2, views: 4}",
            "data.views=[r2n2_00, r2n2_01, r2n2_02]", "data.val_views=null", "data.train_views=null",
            "model.encoder.params={channels: [4, 8], stride: 2, out_channels: 6, image: true, context: true}",
            "model.fuser.params.resolution=8", "model.decoder.params={resolution: 16, channels: [4, 8], depth: 1}"]


def run_bench(script: str, monkeypatch, capsys, *args) -> tuple[int, str, str]:
    """A bench script run in this process as its command line would: its exit code, stdout and stderr."""
    import runpy

    path = str(ROOT / "bench" / script)
    monkeypatch.setattr("sys.argv", [path, *map(str, args)])
    code = 0
    try:
        runpy.run_path(path, run_name="__main__")
    except SystemExit as done:
        code = done.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_ray_depths_reads_each_views_rays_through_its_camera(rig_run, tmp_path, capsys, monkeypatch):
    from recon.core.run.checkpoint import save_checkpoint

    run, data = rig_run
    code, out, _ = run_bench("ray_depths.py", monkeypatch, capsys, run / "checkpoints" / "best.pt", "--data", data)
    rows = out.splitlines()[1:]
    assert code == 0 and rows[-1].startswith("all") and len(rows) == 2  # the one test sample's kind, then all
    figures = [float(x) for x in rows[-1].split()[1:]]
    assert len(figures) == 6 and all(0 <= f < 16 for f in figures)  # errors within the grid, shares within 1
    hull = load_pipeline("visual_hull", RIG_TINY[:8] + ["model.encoder.params.size=32"])  # lifts, predicts no rays
    other = save_checkpoint(tmp_path / "hull.pt", spec=hull, model=build_model(hull))
    code, _, err = run_bench("ray_depths.py", monkeypatch, capsys, other, "--data", data)
    assert code == 2 and "its fuser predicts no rays" in err


def test_the_bench_commands_of_the_r2n2_experiments_run_on_a_rigs_model(rig_run, capsys, monkeypatch):
    run, data = rig_run
    code, out, _ = run_bench("hull_cap.py", monkeypatch, capsys, run, data, "--views", 2)
    assert code == 0 and len([r for r in out.splitlines() if r.startswith("| ") and "kind" not in r]) == 1
    code, out, _ = run_bench("thresholds_by_views.py", monkeypatch, capsys, run, data, "--views", "1,3")
    assert code == 0 and out.count("*") >= 4  # a best threshold starred in each row: two splits, two counts
    code, out, _ = run_bench("error_shells.py", monkeypatch, capsys, run, data, "--views", "1,3")
    rows = [r for r in out.splitlines() if r.startswith("| 1 ") or r.startswith("| 3 ")]
    assert code == 0 and len(rows) == 4 and all(len(r.split("|")) == 12 for r in rows)
    for script, args, message in (("hull_cap.py", (run, data, "--views", 4), "--views must be 1 to 3"),
                                  ("thresholds_by_views.py", (run, data, "--views", "0"), "--views 0: give numbers"),
                                  ("error_shells.py", (run, data, "--views", "x"), "--views x: give numbers"),
                                  ("error_shells.py", (run, data, "--views", "1,4"), "from 1 to 3, separated")):
        code, _, err = run_bench(script, monkeypatch, capsys, *args)
        assert code == 2 and message in err, (script, err)


def test_error_shells_counts_wrong_voxels_by_their_distance_from_the_surface(tmp_path, capsys, monkeypatch):
    import runpy

    from scipy import ndimage

    shells = runpy.run_path(str(ROOT / "bench" / "error_shells.py"))["shells"]
    truth = np.zeros((12, 12, 12), dtype=bool)
    truth[4:8, 4:8, 4:8] = True  # 64 voxels, 56 of them on its outer layer
    grown = ndimage.binary_dilation(truth, np.ones((3, 3, 3)))
    far = truth.copy()
    far[0, 0, 0] = far[2, 4, 4] = True  # 4 and 2 voxels out
    np.testing.assert_array_equal(shells(grown, truth), [[grown.sum() - 64, 0, 0, 0], [0, 0, 0, 0]])
    np.testing.assert_array_equal(shells(truth & ~(truth ^ ndimage.binary_erosion(truth)), truth),
                                  [[0, 0, 0, 0], [56, 0, 0, 0]])
    np.testing.assert_array_equal(shells(far, truth), [[0, 1, 0, 1], [0, 0, 0, 0]])
    script = str(ROOT / "bench" / "error_shells.py")
    monkeypatch.setattr("sys.argv", [script, str(tmp_path / "nothing"), str(tmp_path)])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(script, run_name="__main__")
    assert done.value.code == 2 and "nothing" in capsys.readouterr().err


@pytest.mark.parametrize("pipeline, sets", [("recon_lift_r2n2_cpu", RIG_TINY[:3]),
                                            ("recon_lift_cpu", ["data.resolution=16", "data.samples=8",
                                                                "data.image_size=32", "data.pose=yaw"])])
def test_surface_tolerance_rebuilds_the_generators_shapes_and_scores_them_moved(pipeline, sets, capsys, monkeypatch):
    from recon.core.data.generator import Settings, generate_sample, posed_shape
    from recon.core.data.voxelize import voxelize_exact

    settings = Settings.of(load_pipeline(pipeline, sets).data)
    for index in range(3):  # the figures are of the dataset's own shapes, as the generator voxelises them
        _, shape, _, pose = posed_shape(settings, index)
        np.testing.assert_array_equal(voxelize_exact(shape, pose, settings.resolution),
                                      generate_sample(settings, index).voxels)
    code, out, _ = run_bench("surface_tolerance.py", monkeypatch, capsys, "--pipeline", pipeline,
                             *[a for s in sets for a in ("--set", s)], "--split", "train")
    rows = {row.split()[1]: [float(x) for x in row.split()[2:]] for row in out.splitlines() if row.startswith("IoU")}
    assert code == 0 and set(rows) == {"shifted", "grown", "shrunk"}
    for how, scores in rows.items():
        assert len(scores) == 6 and 0 < scores[-1] < scores[0] < 1, how
    for how in ("grown", "shrunk"):  # nested offsets: the farther, the lower
        assert rows[how] == sorted(rows[how], reverse=True), how
    pixels = float(out.splitlines()[-1].split("median ")[1].split()[0])
    assert pixels == 2.0 if pipeline == "recon_lift_cpu" else 0 < pixels  # the five views: 32 px over 16 voxels
    paper = ("--pipeline", pipeline, "--set", "data.voxelizer=paper")
    for args, message in ((("--pipeline", "no_such_pipeline"), "no_such_pipeline"), (paper, "the 'exact' voxeliser")):
        code, _, err = run_bench("surface_tolerance.py", monkeypatch, capsys, *args)
        assert code == 2 and message in err, err
