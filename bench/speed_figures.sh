#!/usr/bin/env bash
# The figures of docs/speed.md's precision, roofline and scale sections, each from one `recon bench`
# process, with the machine's load beside each (the figures are ratios measured in one process, but
# a loaded machine still moves them):
#   precision   the reference pipeline at one sample and at batch 8 in bfloat16 beside float32, and
#               Pix2Vox-A in float32 on the same sample
#   roofline    every shipped pipeline's FLOPs a sample and the fraction of the machine's peak it reaches
#   resolution  every shipped pipeline at 32^3, 64^3 and 128^3: time, peak memory, FLOPs a sample
#   views       the pipelines that take any number of views, at 1 to 24 views
# Usage: bash bench/speed_figures.sh [OUTDIR] (default bench-speed/); STEPS="roofline views" picks steps,
#        PIPELINES="a b" the pipelines of roofline and resolution.
set -u -o pipefail
USAGE="[OUTDIR]" source "$(dirname "$0")/lib/usage.bash"
out="${1:-bench-speed}"
mkdir -p "$out"
py="${PYTHON:-python}"
all="enhanced_pix2vox_cpu recon_lift_cpu learned_hull_cpu recon_lift_r2n2_cpu visual_hull enhanced_pix2vox
     enhanced_pix2vox_shapenet recon_lift recon_lift_shapenet pix2vox_f pix2vox_a"
bench() {  # bench NAME ARGS...: NAME.txt holds the figures, NAME.err the messages; the load before and after
  local name="$1"; shift
  echo "### $name: recon bench --threads 2 $* (load before: $(cut -d' ' -f1-3 /proc/loadavg))" | tee -a "$out/log.txt"
  COLUMNS=140 "$py" -m recon.core.cli bench --threads 2 "$@" >"$out/$name.txt" 2>"$out/$name.err"
  echo "rc $?; load after: $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out/log.txt"
}
for step in ${STEPS:-precision roofline resolution views}; do
  case $step in
    precision) bench precision --pipeline enhanced_pix2vox --precision bfloat16 --against pix2vox_a \
                 --no-train --no-data --repeats 5 ;;
    roofline) for p in ${PIPELINES:-$all}; do
                bench "roofline-$p" --pipeline "$p" --precision float32 --no-second-precision --no-train --no-data --repeats 3
              done ;;
    resolution) for p in ${PIPELINES:-$all}; do
                  bench "resolution-$p" --pipeline "$p" --precision float32 --sweep resolution=32,64,128 --repeats 2
                done ;;
    views) for p in recon_lift_r2n2_cpu recon_lift_shapenet learned_hull_cpu visual_hull; do
             bench "views-$p" --pipeline "$p" --precision float32 --sweep views=1,2,3,5,8,12,24 --repeats 2
           done ;;
    *) echo "unknown step '$step' (known: precision, roofline, resolution, views)" >&2; exit 2 ;;
  esac
done
