#!/usr/bin/env bash
# The 3-slot material task of the small recipe (configs/train/small_material_audio.yaml: 1,000 on-the-fly clips,
# 15 epochs, seed 0) trained three ways, the same clips and seeds: slots in sampling order (the only order before
# object_order existed), by first impact (the default), and with the Hungarian (permutation-invariant) loss.
# Resumable: an interrupted run continues with --resume.  Then summarize.py writes results.md.
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT=experiments/results/slot_order/runs
run() {  # NAME ARGS...
  local name=$1; shift
  if [ -f "$OUT/$name/metrics.json" ]; then return; fi
  local resume=""
  if [ -f "$OUT/$name/last.pt" ]; then resume="--resume"; fi
  .venv/bin/audible-shapes train small_material_audio --out "$OUT/$name" --quiet $resume "$@"
}
run sampling --slot-order sampling
run first_impact --slot-order first_impact
run hungarian --slot-order first_impact --slot-matching hungarian
.venv/bin/python experiments/results/slot_order/summarize.py
