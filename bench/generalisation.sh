#!/usr/bin/env bash
# Issue 32's benchmark (docs/generalisation.md): a run of the five views at 64 px and 64^3 evaluated, each
# beside the visual hull of the true masks per kind, on its own test split, on the default eight-kind split
# (recon_lift_cpu's data, where its 0.900 was measured), and on the two held-out sets; then one table.
#   bash bench/generalisation.sh RUN [OUT]
# RUN: a run folder, e.g. of `recon run --pipeline recon_lift_general_cpu`. OUT (default runs/generalisation)
# holds the reports and the three datasets, each made once and reused.
set -euo pipefail
USAGE="RUN [OUT]" source "$(dirname "$0")/lib/usage.bash"
cd "$(dirname "$0")/.."

RUN=${1:?a run folder}
OUT=${2:-runs/generalisation}
mkdir -p "$OUT"
[[ -f "$OUT/default/manifest.json" ]] || recon data generate --pipeline recon_lift_cpu --out "$OUT/default"
recon evaluate --run "$RUN" --against-hull --out "$OUT/own"
recon evaluate --run "$RUN" --data "$OUT/default" --against-hull --out "$OUT/eight-kinds"
for set in heldout-families second-appearance; do
  recon evaluate --run "$RUN" --split "$set" --data "$OUT/$set" --against-hull --out "$OUT/$set"
done
python bench/generalisation_table.py "$OUT"/own/report.json "$OUT"/eight-kinds/report.json \
  "$OUT"/heldout-families/report-heldout-families.json "$OUT"/second-appearance/report-second-appearance.json
