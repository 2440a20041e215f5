#!/usr/bin/env bash
# Regenerates docs/comparison.md: the paper's ablation and the reference pipelines side by side,
# each trained with the same budget (data, epochs, batch) on the same dataset and evaluated on
# the same test split. At CPU size (32 px views, 32^3 grids, 400 samples, 16 epochs) the whole
# set takes about half an hour on 2 cores; raise the budget with the variables below.
#   bash bench/comparison.sh            # then read docs/comparison.md
#   SKIP="pix2vox_a" bash bench/comparison.sh   # leave runs out (named under the table)
# The text from "## What it shows" on in docs/comparison.md is kept: only the table is rewritten.
set -euo pipefail
USAGE="(settings in the environment, below)" source "$(dirname "$0")/lib/usage.bash"
cd "$(dirname "$0")/.."

OUT=${OUT:-runs/comparison}
DATA=${DATA:-datasets/comparison}
SAMPLES=${SAMPLES:-400}
RES=${RES:-32}
PX=${PX:-32}
EPOCHS=${EPOCHS:-16}
SKIP=${SKIP:-}

budget=(--set data.samples="$SAMPLES" --set data.resolution="$RES" --set data.image_size="$PX"
        --set train.epochs="$EPOCHS" --set train.batch_size=16 --set train.accumulation_steps=1
        --set train.device=cpu --set data.num_workers=0)
random_init=(--set model.encoder.params.weights=none)

run() {  # run NAME PIPELINE [--set ...]
  local name=$1 pipeline=$2
  shift 2
  if [[ " $SKIP " == *" $name "* ]]; then echo "== $name: skipped"; return; fi
  if [ -f "$OUT/$name/report.json" ]; then echo "== $name: done already"; return; fi
  # An interrupted run goes on from its last checkpoint (same weights as an uninterrupted one).
  if [ -f "$OUT/$name/checkpoints/last.pt" ]; then
    echo "== $name: resuming"
    recon run --resume "$OUT/$name" --quiet
    return
  fi
  rm -rf "${OUT:?}/$name"
  echo "== $name"
  recon run --pipeline "$pipeline" --data "$DATA" --out "$OUT/$name" --quiet "${budget[@]}" "$@"
}

mkdir -p "$OUT"
run visual_hull           visual_hull
run enhanced_pix2vox_cpu  enhanced_pix2vox_cpu
run ablation_mean_fusion  enhanced_pix2vox_cpu --set model.fuser.type=mean
run ablation_bce_only     enhanced_pix2vox_cpu --set loss.type=bce
run ablation_no_postproc  enhanced_pix2vox_cpu --set 'postproc=[]'
run enhanced_pix2vox      enhanced_pix2vox "${random_init[@]}" --set model.decoder.params.resolution="$RES"
run pix2vox_f             pix2vox_f "${random_init[@]}" --set model.encoder.params.freeze=false
run pix2vox_a             pix2vox_a "${random_init[@]}" --set model.encoder.params.freeze=false
run recon_lift_cpu        recon_lift_cpu --set model.decoder.params.resolution="$RES"

runs=(visual_hull enhanced_pix2vox_cpu ablation_mean_fusion ablation_bce_only ablation_no_postproc
      enhanced_pix2vox pix2vox_f pix2vox_a recon_lift_cpu)
done=() missing=()
for name in "${runs[@]}"; do
  if [ -f "$OUT/$name/report.json" ]; then done+=("$OUT/$name"); else missing+=("$name"); fi
done
doc=docs/comparison.md
kept=$(sed -n '/^## What it shows/,$p' "$doc" 2>/dev/null || true)
{
  echo "# The comparison"
  echo
  echo "Every learned pipeline trained from random initialisation with the same budget on the same"
  echo "synthetic dataset ($SAMPLES samples, ${PX} px views, ${RES}^3 grids, $EPOCHS epochs, batch 16) and"
  echo "evaluated on the same test split. Regenerate with \`bash bench/comparison.sh\`"
  echo "(SAMPLES=$SAMPLES RES=$RES PX=$PX EPOCHS=$EPOCHS)."
  echo
  recon compare "${done[@]}" --format markdown
  if [ ${#missing[@]} -gt 0 ]; then
    echo
    echo "Not in the table (skipped or not finished): ${missing[*]}."
  fi
  if [ -n "$kept" ]; then
    echo
    echo "$kept"
  fi
} > "$doc.tmp"
mv "$doc.tmp" "$doc"
echo "wrote $doc"
