#!/usr/bin/env bash
# Set up (idempotent), lint with ruff and run the whole test suite (what CI runs). Extra arguments go to pytest,
# e.g. `bash scripts/test.sh -m "not slow"` for the quick inner loop.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# the HTML report is tested in a real browser: Debian's headless Chromium
if ! dpkg-query -W -f='${Status}' chromium 2>/dev/null | grep -q "install ok installed"; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "test: installing Debian package chromium (for the report's browser test)"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
# the linter first (configured in pyproject.toml): a lint error fails the run before any test
.venv/bin/ruff check --quiet .
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
# two test workers on two cores: one BLAS/OpenMP thread each (oversubscribed threads made small solves 100x slower)
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
exec .venv/bin/python -m pytest -q -n 2 --dist loadfile "$@"
