#!/usr/bin/env bash
# Refresh requirements.lock from pyproject.toml's ranges: every direct and transitive package at an exact
# version with its hashes (uv pip compile), for Python 3.11 on x86_64 Linux, the machines this project runs on.
# Extra arguments go to uv, e.g. `bash scripts/lock.sh --upgrade-package trimesh` or `--upgrade`.
# Afterwards: `bash scripts/test.sh` (setup.sh installs the new lock, then the whole suite runs) and commit both files.
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-.venv/bin/uv}
if [ ! -x "$UV" ]; then
  UV=$(command -v uv) || { echo "lock: uv not found: run bash scripts/setup.sh first (it installs uv into .venv)" >&2; exit 1; }
fi
"$UV" pip compile pyproject.toml --all-extras --generate-hashes \
  --python-version 3.11 --python-platform x86_64-unknown-linux-gnu \
  --no-header --annotation-style line \
  --output-file requirements.lock.tmp "$@"
{ echo "# The tested environment: every package at an exact version with its hashes. Made by scripts/lock.sh"
  echo "# (uv pip compile pyproject.toml --all-extras --generate-hashes --python-version 3.11"
  echo "#  --python-platform x86_64-unknown-linux-gnu); installed by scripts/setup.sh. Do not edit by hand."
  cat requirements.lock.tmp; } > requirements.lock
rm -f requirements.lock.tmp
echo "lock: wrote requirements.lock ($(grep -c '^[a-z0-9]' requirements.lock) packages)"
