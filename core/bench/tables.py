"""``recon bench``'s figures as tables on the terminal (``--json`` prints them as they are)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.1f} ms"


def _precision_rows(result: dict[str, Any]) -> list[tuple[str, str]]:
    """The reduced precision against float32, timed in this process."""
    speedup, times = result["reduced_speedup"], result["precisions"]
    reduced = speedup["precision"]
    rows = []
    for label, key, ratio in (("1 sample", "model_s", "one_sample"), (f"batch {result['batch']}", "batch_model_s",
                                                                       "batch")):
        rows.append((
            f"{reduced} against float32, {label}: speed-up",
            f"{speedup[ratio]:.2f}x ({_ms(times['float32'][key])} / {_ms(times[reduced][key])})",
        ))
    rows.append(("  the bare encoder's, 1 sample", f"{speedup['encoder_one_sample']:.2f}x"))
    return rows


def _roofline_rows(result: dict[str, Any]) -> list[tuple[str, str]]:
    roof = result["roofline"]
    rows = [("arithmetic per sample (PyTorch's count): model / encoder",
             f"{roof['model_gflop']:.2f} / {roof['encoder_gflop']:.2f} GFLOP")]
    for name, peak in roof["peak"].items():
        done = roof["achieved"][name]
        rows += [
            (f"machine peak in {name}: matrix product by torch.mm (side {peak['matmul_side']}) / as a 1x1 "
             f"convolution (side {peak['conv_side']}), copy",
             f"{peak['matmul_gflop_s']:.1f} / {peak['conv_gflop_s']:.1f} GFLOP/s, {peak['copy_gb_s']:.1f} GB/s "
             f"(ridge {peak['ridge_flop_per_byte']:.1f} FLOP/byte)"),
            (f"  of it achieved in {name}: model, 1 sample / batch",
             f"{done['model_one_sample']:.1%} / {done['model_batch']:.1%}"),
            ("  the bare encoder, 1 sample / batch", f"{done['encoder_one_sample']:.1%} / {done['encoder_batch']:.1%}"),
        ]
        if max(done.values()) > 1:
            # oneDNN's convolutions can outrun the peak's two products (far so in an emulated precision).
            rows.append((f"  (above {name}'s measured peak: the model's convolutions", "are faster here than its "
                         "products, so this is no roofline)"))
    return rows


def _against_rows(result: dict[str, Any]) -> list[tuple[str, str]]:
    precision = result["precision"]["precision"]
    rows = [(
        f"{result['against']} (float32) on the same sample ({result['against_resolution']}^3) / this model "
        f"({precision})",
        f"{result['against_over_model']:.2f}x ({_ms(result['against_s'])} / {_ms(result['against_model_s'])})",
    )]
    if precision != "float32":
        rows.append(("  / this model in float32", f"{result['against_over_model_float32']:.2f}x "
                                                    f"({_ms(result['against_model_float32_s'])})"))
    rows.append((
        "  their arithmetic per sample",
        f"{result['against_gflops'] / result['model_gflops']:.2f}x "
        f"({result['against_gflops']:.1f} / {result['model_gflops']:.1f} GFLOP)",
    ))
    return rows


def _training_rows(result: dict[str, Any]) -> list[tuple[str, str]]:
    return [
        (
            f"training step ({result['train_precision']}) / encoder fwd+bwd",
            f"{result['train_step_over_encoder']:.3f}x "
            f"({result['train_step_s']:.3f} s / {result['encoder_fwd_bwd_s']:.3f} s)",
        ),
        (
            "  of it the optimizer's update / encoder fwd+bwd",
            f"{result['optimizer_step_s'] / result['encoder_fwd_bwd_s']:.3f}x ({result['optimizer_step_s']:.3f} s)",
        ),
        ("training samples/s", f"{result['train_samples_s']:.2f}"),
        ("peak memory, training steps", f"{result['peak_memory_training_mib']:.0f} MiB"),
    ]


def _inference_rows(result: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [
        (
            "inference, 1 sample: model / bare encoder",
            f"{result['model_over_encoder']:.3f}x ({_ms(result['model_s'])} / {_ms(result['encoder_s'])})",
        ),
        (
            "  with post-processing"
            + (f", averaged over {result['turns']} turns (eval.symmetries)" if result["turns"] > 1 else "")
            + " / bare encoder",
            f"{result['model_postproc_over_encoder']:.3f}x",
        ),
        (
            f"throughput, batch {result['batch']}",
            f"{result['throughput_samples_s']:.2f} samples/s "
            f"({result['batch_model_over_encoder']:.3f}x the encoder's time)",
        ),
        ("peak memory, inference", f"{result['peak_memory_inference_mib']:.0f} MiB"),
    ]
    if result["optimised"]:
        folds = "undone: it changed the output" if result["fold_undone"] else f"{result['folded_batchnorms']}"
        rows.append((
            "inference as `recon reconstruct` runs it: channels-last, batch norms folded (max |change| of logits)",
            f"{folds} ({result['fold_bn_max_abs_diff']:.2e})",
        ))
    else:
        rows.append(("inference", "eager, the model as trained (--eager)"))
    return rows


def print_table(result: dict[str, Any]) -> None:
    precision = result["precision"]
    why = f": {precision['why']}" if precision["why"] else ""
    table = Table(
        "measure",
        "value",
        title=f"recon bench: {result['pipeline']} on {result['device']} "
        f"({result['views']} views, {result['image_size']} px, {result['resolution']}^3, "
        f"{result['threads']} threads; inference in {precision['precision']}, --precision {precision['asked']}{why})",
    )
    rows = _inference_rows(result) + (_precision_rows(result) if "reduced_speedup" in result else [])
    rows += _roofline_rows(result)
    if "against_s" in result:
        rows += _against_rows(result)
    if "compile_s" in result:
        rows.append(("torch.compile, first call", f"{result['compile_s']:.1f} s"))
    if "compile_error" in result:
        rows.append(("torch.compile failed (eager figures)", result["compile_error"]))
    if "train_step_s" in result:
        rows += _training_rows(result)
    if "loader_samples_s" in result:
        rows += [
            (
                f"loader samples/s (batch {result['loader_batch']}, {result['loader_workers']} workers)",
                f"{result['loader_samples_s']:.1f}"
                + (f" ({result['loader_over_training']:.1f}x training)" if "loader_over_training" in result else ""),
            ),
            ("dataset generation samples/s", f"{result['generation_samples_s']:.1f}"),
        ]
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def print_sweep(result: dict[str, Any]) -> None:
    """One row per point of ``--sweep``: one sample's time, peak memory and arithmetic; below the
    table, why a point was not run."""
    precision, axis = result["precision"], result["axis"]
    table = Table(axis, "1 sample", "peak memory", "GFLOP a sample", "GFLOP/s", "parameters",
                  title=f"recon bench --sweep {axis}: {result['pipeline']} on {result['device']}, "
                        f"{result['threads']} threads, in {precision['precision']}")
    refused = []
    for point in result["points"]:
        if "error" in point:
            table.add_row(str(point[axis]), "not run (below)")
            refused.append(f"{axis} {point[axis]}: {point['error']}")
            continue
        table.add_row(str(point[axis]), _ms(point["model_s"]), f"{point['peak_memory_mib']:.0f} MiB",
                      f"{point['gflop']:.2f}", f"{point['gflop_s']:.1f}", f"{point['parameters'] / 1e6:.2f}M")
    console = Console()
    console.print(table)
    for line in refused:
        console.print(f"  not run at {line}", markup=False, highlight=False)
