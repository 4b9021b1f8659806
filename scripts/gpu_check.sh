#!/usr/bin/env bash
# The prepared device check (docs/training.md#gpu-check): step times of each modality at the paper's sizes in
# float32 and bfloat16, the on-the-fly feed rate with 8 and 16 workers, and a short run of the full A+V material
# config, written to OUT/gpu_check.json (default: $OUT, the device tool's folder, else out/gpu_check).
# At most 10 minutes; every part is recorded as it finishes.  On the device machine the system Python (with its
# torch) runs the repo from source: PYTHON=python3 bash scripts/gpu_check.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
DEST=${1:-${OUT:-out/gpu_check}}
export PYTHONPATH="$PWD:$PWD/benchmarks${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
timeout 590 "$PYTHON" benchmarks/gpu_check.py -o "$DEST"
