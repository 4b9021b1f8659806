#!/usr/bin/env bash
# Reproduces experiments/results/calibration/: `audible-shapes calibrate` on real recordings of the benchmark
# (plain-bar and plate meshes), then results.md from the JSON outputs.
#   bash experiments/results/calibration/run.sh [BENCH_DIR]
# BENCH_DIR: a benchmark built by `audible-shapes realdata build -o BENCH_DIR` (built there when missing; ~1.2 min).
set -euo pipefail
cd "$(dirname "$0")/../../.."
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
BENCH=${1:-data/realbench}
OUT=experiments/results/calibration
CLI=.venv/bin/audible-shapes
[ -f "$BENCH/manifest.csv" ] || $CLI realdata build -o "$BENCH" --no-progress
C=$BENCH/clips
# name | clip | mesh | material | size (m, bounding-box diagonal; a guess, see results.md) | extra options
while IFS='|' read -r name clip mesh material size extra; do
  [ -z "$name" ] && continue
  # shellcheck disable=SC2086
  $CLI calibrate "$C/$clip" --mesh "$mesh" --material "$material" --size "$size" --mode-budget 100 --min-spacing 0.03 $extra \
    -o "$OUT/$name" > /dev/null
done <<'LIST'
xylophone_c5|fluidr3/wood-xylophone-xylophone_c_5_0862.wav|bar|wood|0.3|
xylophone_fsharp4|fluidr3/wood-xylophone-xylophone_fsharp_4_0864.wav|bar|wood|0.35|
marimba_c5|fluidr3/wood-marimba-marimba_c_5_0671.wav|bar|wood|0.35|
marimba_c4|fluidr3/wood-marimba-marimba_c_4_0673.wav|bar|wood|0.5|
glockenspiel_g7|fluidr3/metal-glockenspiel-glocken_g7_1409.wav|bar|steel|0.08|
glockenspiel_c8|fluidr3/metal-glockenspiel-glocken_c8_0098.wav|bar|steel|0.07|
alum1_bar|pyo/metal-aluminium_object-alum1.wav|bar|aluminum|0.3|
alum2_bar|pyo/metal-aluminium_object-alum2.wav|bar|aluminum|0.3|
alum3_plate|pyo/metal-aluminium_object-alum3.wav|plate|aluminum|0.3|
LIST
.venv/bin/python experiments/results/calibration/summarize.py "$OUT"
.venv/bin/python experiments/results/calibration/spectrograms.py "$BENCH"
