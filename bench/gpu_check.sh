#!/usr/bin/env bash
# The checks that need a CUDA GPU, in under 5 minutes, ending in one table:
#   1. the suite's CUDA-marked tests (GradScaler scaling, pinned loader memory, NCCL DDP on 2+ GPUs)
#   2. one epoch of mixed-precision (float16) training of the reference pipeline, 224 px / 64^3, 64 samples
#   3. `recon bench` of the reference pipeline on CUDA with float16 autocast
# Every step runs under its own time limit and the script goes on after a failure, so one broken
# step still leaves the others' figures; the exit status is 1 when any step failed.
# Usage: bench/gpu_check.sh [WORKDIR]   (default: a fresh temporary folder, kept for inspection)
set -u -o pipefail
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then  # usage: the comment above
  echo "usage: bash $0 [WORKDIR]"
  sed -n '2,/^set /p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
  exit 0
fi

cd "$(dirname "$0")/.."
work="${1:-$(mktemp -d -t recon-gpu-check-XXXXXX)}"
mkdir -p "$work"
py="${PYTHON:-python}"
status=0
declare -a rows=()

step() {  # step NAME LIMIT_S COMMAND...: run it, log to WORK/NAME.log, remember PASS/FAIL and seconds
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
    rows+=("$name|$verdict|$((SECONDS - start)) s")
}

if ! "$py" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "no CUDA GPU is visible to torch (nvidia-smi: $(nvidia-smi -L 2>&1 | head -n 1)); nothing to check" >&2
    exit 1
fi

step cuda-tests 120 "$py" -m pytest -q -m cuda -p no:cacheprovider

step train-amp 210 "$py" -m recon.core.cli run --pipeline enhanced_pix2vox --data "$work/data" --out "$work/run" --quiet \
    --set model.encoder.params.weights=none --set data.samples=64 --set train.epochs=1 \
    --set train.device=cuda --set train.amp=true --set eval.report_samples=0

step bench-cuda 150 "$py" -m recon.core.cli bench --pipeline enhanced_pix2vox --device cuda --float16 \
    --repeats 5 --json
cp "$work/bench-cuda.log" "$work/bench.json" 2>/dev/null

"$py" - "$work" "${rows[@]}" <<'EOF'
import json, sys
from pathlib import Path

work, rows = Path(sys.argv[1]), [r.split("|") for r in sys.argv[2:]]
import torch
print(f"\nrecon GPU check on {torch.cuda.get_device_name(0)} x{torch.cuda.device_count()}, torch {torch.__version__}")
table = [("step", "result", "time")] + [tuple(r) for r in rows]
metrics = work / "run" / "metrics.jsonl"
if metrics.is_file():
    m = json.loads(metrics.read_text().splitlines()[-1])
    table += [("train: samples/s (float16 autocast)", f"{m['samples_per_s']:.1f}", ""),
              ("train: loss, val IoU after 1 epoch", f"{m['loss']:.4f}, {m['val_iou']:.4f}", "")]
try:
    text = (work / "bench.json").read_text()
    b = json.loads(text[text.index("{"):text.rindex("}") + 1])
    table += [
        ("bench: model / encoder, 1 sample", f"{b['model_over_encoder']:.3f}x", f"{b['model_s'] * 1e3:.1f} ms"),
        (f"bench: throughput, batch {b['batch']}", f"{b['throughput_samples_s']:.1f} samples/s", ""),
        ("bench: train step / encoder fwd+bwd", f"{b['train_step_over_encoder']:.3f}x", f"{b['train_step_s'] * 1e3:.1f} ms"),
        ("bench: loader / training samples/s", f"{b['loader_over_training']:.2f}x", f"{b['loader_samples_s']:.0f} samples/s"),
        ("bench: peak GPU memory, inference / training", f"{b['peak_memory_inference_mib']:.0f} / {b['peak_memory_training_mib']:.0f} MiB", ""),
    ]
except (OSError, ValueError, KeyError) as e:
    table.append(("bench figures", f"unavailable ({type(e).__name__})", ""))
width = [max(len(r[i]) for r in table) for i in range(3)]
for i, r in enumerate(table):
    print("  ".join(c.ljust(w) for c, w in zip(r, width)))
    if i == 0:
        print("  ".join("-" * w for w in width))
print(f"\nlogs in {work}")
EOF
exit $status
