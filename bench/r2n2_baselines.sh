#!/usr/bin/env bash
# The baselines beside recon_lift_r2n2_cpu on its dataset (docs/experiments.md, recon_lift_r2n2_cpu):
#   OUT/hull  the visual hull of the true masks through each view's camera (nothing trained)
#   OUT/p2v   the paper's design at CPU size (enhanced_pix2vox_cpu), its attention over a fixed view
#             set swapped for view_attention (any number of views), trained on the same data and views
#             as the lift pipeline (8 of the 24 at random, the first 1-8 a batch), with its augmentation
# Usage: bash bench/r2n2_baselines.sh D OUT   (D: `recon data generate --pipeline recon_lift_r2n2_cpu --out D`)
set -euo pipefail
USAGE="D OUT" source "$(dirname "$0")/lib/usage.bash"
if [[ $# -ne 2 ]]; then
  echo "usage: bash $0 D OUT (the dataset folder and where the two runs go; --help says more)" >&2
  exit 2
fi
data="$1" out="$2"
rig=(--set 'data.rig={type: r2n2}' --set data.view_draw=random --set data.resolution=32 --set data.image_size=64
     --set 'data.views=[r2n2_00, r2n2_01, r2n2_02, r2n2_03, r2n2_04, r2n2_05, r2n2_06, r2n2_07]')
recon run --pipeline visual_hull --data "$data" --out "$out/hull" "${rig[@]}" \
  --set model.encoder.params.size=64 --set model.fuser.params.resolution=32
recon run --pipeline enhanced_pix2vox_cpu --data "$data" --out "$out/p2v" "${rig[@]}" \
  --set 'data.train_views=[1, 8]' --set data.samples=1000 --set data.augment.background_swap.p=1.0 \
  --set 'data.augment.color_jitter={p: 0.8, per: sample, hue: 0.5, brightness: 0.1, contrast: 0.1, saturation: 0.1}' \
  --set model.fuser.type=view_attention --set 'model.fuser.params={hidden: 128, dropout: 0.5}'
