#!/usr/bin/env bash
# Not part of CI: does today's PyPI still work with this project? Resolves pyproject.toml's ranges alone, without
# requirements.lock, into a throwaway virtual environment, prints what moved against the lock, lints and runs the
# fast tests (-m "not slow"). Run it before refreshing the lock (scripts/lock.sh), and now and then, so that the
# next upstream break is found here before a user finds it. Extra arguments go to pytest. The environment
# (about 7 GB) is deleted at the end; set KEEP_ENV=1 to keep it.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
env_dir=$(mktemp -d "${TMPDIR:-/tmp}/audible-shapes-latest.XXXXXX")
if [ "${KEEP_ENV:-0}" != 1 ]; then trap 'rm -rf "$env_dir"' EXIT; fi
echo "check_latest: resolving pyproject.toml's ranges (no lock) into $env_dir"
"$PYTHON" -m venv "$env_dir"
"$env_dir/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade -e '.[test,dev]'
"$env_dir/bin/python" -m pip check
echo "check_latest: packages that resolve differently from requirements.lock (lock -> latest):"
"$env_dir/bin/python" - <<'PY'
import re
from importlib import metadata
from pathlib import Path

moved = 0
for line in Path("requirements.lock").read_text().splitlines():
    match = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)", line)
    if not match:
        continue
    try:
        now = metadata.version(match.group(1))
    except metadata.PackageNotFoundError:
        now = "(not installed)"
    if now != match.group(2):
        moved += 1
        print(f"  {match.group(1)}: {match.group(2)} -> {now}")
print(f"  {moved} moved" if moved else "  none: the lock is today's resolution")
PY
"$env_dir/bin/ruff" check --quiet .
export PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl} AUDIBLE_SHAPES_UNLOCKED=1
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
"$env_dir/bin/python" -m pytest -q -n 2 --dist loadfile -p no:cacheprovider -m "not slow" "$@"
echo "check_latest: the fast tests pass with today's releases"
