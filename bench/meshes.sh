#!/usr/bin/env bash
# The mesh benchmark of docs/meshes.md: a checkpoint of the synthetic kinds evaluated on 32 meshes of
# eight other kinds (bench/novel_meshes.py), beside the visual hull of the same views (the same rendered
# dataset), and the hull on the checkpoint's own synthetic test split for reference.
#   CHECKPOINT=runs/<main job>/checkpoints/best.pt SYNTHETIC=datasets/<its dataset> bash bench/meshes.sh
# The checkpoint is one of the five views at 32 px, 32^3 (enhanced_pix2vox_cpu, the main job); the
# reports go to $OUT/{model,hull,hull-synthetic}/ and the meshes and their renderings under $OUT too.
set -euo pipefail
USAGE="(settings in the environment, below)" source "$(dirname "$0")/lib/usage.bash"
cd "$(dirname "$0")/.."

OUT=${OUT:-runs/meshes}
: "${CHECKPOINT:?the checkpoint to evaluate}"
: "${SYNTHETIC:?the synthetic dataset it was trained on}"

python bench/novel_meshes.py "$OUT/novel"
recon evaluate --checkpoint "$CHECKPOINT" --meshes "$OUT/novel" --data "$OUT/rendered" --out "$OUT/model"
# The hull has nothing to train: "training" it makes its checkpoint (40 synthetic samples for its val pass).
recon train visual_hull --set data.resolution=32 --set data.image_size=32 --set data.samples=40 \
  --set data.num_workers=0 --set train.device=cpu --data "$OUT/hull-data" --out "$OUT/hull-run" --quiet
recon evaluate --checkpoint "$OUT/hull-run/checkpoints/best.pt" --meshes "$OUT/novel" --data "$OUT/rendered" \
  --out "$OUT/hull"
recon evaluate --checkpoint "$OUT/hull-run/checkpoints/best.pt" --data "$SYNTHETIC" --out "$OUT/hull-synthetic"
