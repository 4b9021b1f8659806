#!/usr/bin/env bash
# The main job on built-in defaults (sets everything up first): synthesize single-object clips on the fly,
# train the audio material model, evaluate it on held-out synthetic scenes, run the linear-SVM transfer to
# the real FluidR3 recordings and print the results table (out/quickstart/summary.md). Minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
exec .venv/bin/audible-shapes quickstart "$@"
