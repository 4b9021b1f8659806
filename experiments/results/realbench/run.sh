#!/usr/bin/env bash
# The measurements in docs/transfer.md ("Measured: the multi-source benchmark"), in order; results land here.
# Needs the three checkpoints: .venv/bin/audible-shapes train <config> --out runs/<config> for
# ci_material_audio, single_material_audio and small_material_audio.
set -euo pipefail
cd "$(dirname "$0")/../../.."
out=experiments/results/realbench
bench=${BENCH:-data/realbench}
part=${1:-all}   # all, baselines or models
common=(--clips "$bench" --classes metal,wood,membrane --balanced --no-progress)
if [ "$part" != models ]; then
  .venv/bin/audible-shapes realdata build -o "$bench" --no-progress
  cp "$bench/summary.md" "$bench/summary.png" "$out/"
  for protocol in grouped leave-one-source-out; do
    .venv/bin/audible-shapes transfer "${common[@]}" --baselines mfcc,random --protocol "$protocol" -o "$out/baselines_$protocol"
  done
fi
if [ "$part" != baselines ]; then
  for model in ${MODELS:-ci_material_audio single_material_audio small_material_audio}; do
    .venv/bin/audible-shapes transfer "${common[@]}" --checkpoint "runs/$model/checkpoint.pt" --baselines mfcc \
      --protocol leave-one-source-out -o "$out/${model}_leave-one-source-out"
  done
fi
