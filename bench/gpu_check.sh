#!/usr/bin/env bash
# The checks that need a CUDA GPU, in under 6 minutes, ending in one table:
#   1. the suite's CUDA-marked tests (GradScaler scaling, pinned loader memory, NCCL DDP on 2+ GPUs)
#   2. one epoch of mixed-precision (float16) training of the reference pipeline, 224 px / 64^3, 64 samples
#   3. `recon bench` of the reference pipeline on CUDA: inference in eval.precision auto (bfloat16 where
#      the GPU has it, else float16) beside float32, the roofline (the GPU's measured peak product and
#      copy in each precision, the fraction of it the model achieves), Pix2Vox-A in float32 beside it,
#      and training in float16
#   4. the trained model's test split evaluated in auto's precision and in float32, side by side
# Every step runs under its own time limit and the script goes on after a failure, so one broken
# step still leaves the others' figures; the exit status is 1 when any step failed.
# Usage: bench/gpu_check.sh [WORKDIR]   (default: a fresh temporary folder, kept for inspection)
#        bench/gpu_check.sh --summary WORKDIR   (the table again from WORKDIR's logs; needs no GPU)
set -u -o pipefail
USAGE="[WORKDIR] | --summary WORKDIR" source "$(dirname "$0")/lib/usage.bash"

cd "$(dirname "$0")/.."
py="${PYTHON:-python}"

summary() {  # summary WORK: the table of WORK/steps.txt and the figures in the steps' logs
"$py" - "$1" <<'PYEOF'
import json, sys
from pathlib import Path

work = Path(sys.argv[1])
import torch
gpu = f"{torch.cuda.get_device_name(0)} x{torch.cuda.device_count()}" if torch.cuda.is_available() else "no GPU here"
print(f"\nrecon GPU check ({gpu}), torch {torch.__version__}")
steps = work / "steps.txt"
table = [("step", "result", "time")] + [tuple(r.split("|")) for r in (steps.read_text().splitlines() if steps.is_file() else [])]


def figures(name):
    """The JSON a step printed, or None (its log holds other lines before it)."""
    try:
        text = (work / f"{name}.log").read_text()
        return json.loads(text[text.index("{"):text.rindex("}") + 1])
    except (OSError, ValueError):
        return None


metrics = work / "run" / "metrics.jsonl"
if metrics.is_file():
    m = json.loads(metrics.read_text().splitlines()[-1])
    table += [("train: samples/s (float16 autocast)", f"{m['samples_per_s']:.1f}", ""),
              ("train: loss, val IoU after 1 epoch", f"{m['loss']:.4f}, {m['val_iou']:.4f}", "")]
b = figures("bench-cuda")
try:
    p, s, roof = b["precision"], b["reduced_speedup"], b["roofline"]
    table += [
        ("bench: inference precision (auto)", p["precision"], p["why"]),
        ("bench: model / encoder, 1 sample", f"{b['model_over_encoder']:.3f}x", f"{b['model_s'] * 1e3:.1f} ms"),
        (f"bench: throughput, batch {b['batch']}", f"{b['throughput_samples_s']:.1f} samples/s", ""),
        (f"bench: {s['precision']} / float32 speed-up, 1 sample / batch", f"{s['one_sample']:.2f}x / {s['batch']:.2f}x", ""),
        ("bench: GFLOP a sample, model / encoder", f"{roof['model_gflop']:.2f} / {roof['encoder_gflop']:.2f}", ""),
    ]
    for name, peak in roof["peak"].items():
        done = roof["achieved"][name]
        table += [
            (f"bench: peak {name}, mm / 1x1 conv / copy", f"{peak['matmul_gflop_s'] / 1e3:.1f} / {peak['conv_gflop_s'] / 1e3:.1f} TFLOP/s",
             f"{peak['copy_gb_s']:.0f} GB/s"),
            (f"bench: achieved of the {name} peak, model 1 / batch", f"{done['model_one_sample']:.1%} / {done['model_batch']:.1%}",
             f"encoder {done['encoder_one_sample']:.1%} / {done['encoder_batch']:.1%}"),
        ]
    table += [
        (f"bench: {b['against']} (float32) / this model", f"{b['against_over_model']:.2f}x",
         f"{b['against_over_model_float32']:.2f}x against it in float32"),
        (f"bench: train step ({b['train_precision']}) / encoder fwd+bwd", f"{b['train_step_over_encoder']:.3f}x", f"{b['train_step_s'] * 1e3:.1f} ms"),
        ("bench: peak GPU memory, inference / training", f"{b['peak_memory_inference_mib']:.0f} / {b['peak_memory_training_mib']:.0f} MiB", ""),
    ]
except (TypeError, KeyError) as e:
    table.append(("bench figures", f"unavailable ({type(e).__name__})", ""))
try:
    check = json.loads((work / "run" / "report.json").read_text())["precision_check"]
    (a, first), (c, second) = check["precisions"].items()
    table += [(f"eval: test IoU in {a} / {c}", f"{first['iou']:.4f} / {second['iou']:.4f}",
               f"{check['voxels_differ']} of {check['voxels']} voxels differ")]
except (OSError, ValueError, KeyError) as e:
    table.append(("eval precision figures", f"unavailable ({type(e).__name__})", ""))
width = [max(len(r[i]) for r in table) for i in range(3)]
for i, r in enumerate(table):
    print("  ".join(c.ljust(w) for c, w in zip(r, width)))
    if i == 0:
        print("  ".join("-" * w for w in width))
print(f"\nlogs in {work}")
PYEOF
}

if [[ "${1:-}" == "--summary" ]]; then
    [ -d "${2:-}" ] || { echo "usage: bash $0 --summary WORKDIR (a folder an earlier check wrote)" >&2; exit 2; }
    summary "$2"
    exit $?
fi

work="${1:-$(mktemp -d -t recon-gpu-check-XXXXXX)}"
mkdir -p "$work"
: >"$work/steps.txt"
status=0

step() {  # step NAME LIMIT_S COMMAND...: run it, log to WORK/NAME.log, note PASS/FAIL and seconds in WORK/steps.txt
    local name="$1" limit="$2"; shift 2
    local start=$SECONDS rc
    echo "== $name (limit ${limit} s)" >&2
    timeout --signal=INT --kill-after=15 "$limit" "$@" >"$work/$name.log" 2>&1
    rc=$?
    local verdict=PASS
    if [ $rc -ne 0 ]; then
        verdict="FAIL (exit $rc$([ $rc -eq 124 ] && echo ', timed out'))"
        status=1
        tail -n 20 "$work/$name.log" >&2
    fi
    echo "$name|$verdict|$((SECONDS - start)) s" >>"$work/steps.txt"
}

if ! "$py" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "no CUDA GPU is visible to torch (nvidia-smi: $(nvidia-smi -L 2>&1 | head -n 1)); nothing to check" >&2
    exit 1
fi

step cuda-tests 120 "$py" -m pytest -q -m cuda -p no:cacheprovider

step train-amp 210 "$py" -m recon.core.cli run --pipeline enhanced_pix2vox --data "$work/data" --out "$work/run" --quiet \
    --set model.encoder.params.weights=none --set data.samples=64 --set train.epochs=1 \
    --set train.device=cuda --set train.amp=true --set eval.report_samples=0

step bench-cuda 180 "$py" -m recon.core.cli bench --pipeline enhanced_pix2vox --device cuda --precision auto \
    --against pix2vox_a --repeats 5 --json

step eval-precision 60 "$py" -m recon.core.cli evaluate --run "$work/run" --precision auto --against-precision float32 \
    --quiet

summary "$work"
exit $status
