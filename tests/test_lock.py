"""requirements.lock and pyproject.toml agree, and the installed environment is the lock.

The lock (scripts/lock.sh, uv pip compile --generate-hashes) pins every direct and transitive package; the
ranges in pyproject.toml are what ``pip install audible-shapes`` outside our scripts resolves. A dependency
added to one and not the other, or a pin outside its range, fails here.
"""

from __future__ import annotations

import os
import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PROJECT = "audible-shapes"
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")


def parse_lock(text: str) -> dict[str, dict]:
    """``{name: {"version", "hashes", "via"}}`` from a ``uv pip compile --generate-hashes`` file."""
    entries: dict[str, dict] = {}
    current: dict | None = None
    for line in text.splitlines():
        match = _PIN.match(line)
        if match:
            name = canonicalize_name(match.group(1))
            if name in entries:
                raise ValueError(f"{name} is pinned twice in the lock")
            current = entries[name] = {"version": match.group(2), "hashes": [], "via": []}
        elif current is not None and line.strip().startswith("--hash=sha256:"):
            current["hashes"].append(line.strip().removeprefix("--hash=sha256:").rstrip(" \\"))
        elif current is not None and line.strip().startswith("# via"):
            current["via"] += [v.strip() for v in line.strip().removeprefix("# via").split(",") if v.strip()]
    return entries


def direct_requirements(pyproject: dict) -> list[Requirement]:
    project = pyproject["project"]
    reqs = [Requirement(r) for r in project.get("dependencies", [])]
    for extra in project.get("optional-dependencies", {}).values():
        reqs += [Requirement(r) for r in extra]
    return reqs


def lock_mismatches(pyproject: dict, lock_text: str) -> list[str]:
    """Every way in which the lock and pyproject.toml disagree, one line each (empty when they agree)."""
    lock = parse_lock(lock_text)
    problems = []
    direct = {}
    for req in direct_requirements(pyproject):
        direct.setdefault(canonicalize_name(req.name), []).append(req)
    for name, reqs in sorted(direct.items()):
        if name not in lock:
            problems.append(f"{name} is a dependency in pyproject.toml but not in the lock")
            continue
        for req in reqs:
            if not req.specifier.contains(lock[name]["version"], prereleases=True):
                problems.append(f"{name}=={lock[name]['version']} in the lock is outside pyproject.toml's {req}")
    for name, entry in sorted(lock.items()):
        via_project = any(v.startswith(PROJECT) for v in entry["via"])
        if via_project and name not in direct:
            problems.append(f"{name} is in the lock as a direct dependency but not in pyproject.toml")
        if not entry["via"]:
            problems.append(f"{name} is in the lock but nothing requires it (no '# via' line)")
        if name in direct and not via_project:
            problems.append(f"{name} is in pyproject.toml but the lock does not say it is required by {PROJECT}")
        if not entry["hashes"]:
            problems.append(f"{name} has no hash in the lock")
    for spec in pyproject.get("build-system", {}).get("requires", []):
        req = Requirement(spec)
        pinned = lock.get(canonicalize_name(req.name))
        if pinned is None or not req.specifier.contains(pinned["version"], prereleases=True):
            problems.append(f"the build requirement {req} is not satisfied by the lock (setup.sh builds without isolation)")
    return problems


def _read():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return pyproject, (ROOT / "requirements.lock").read_text()


def test_lock_and_pyproject_agree():
    pyproject, lock_text = _read()
    assert lock_mismatches(pyproject, lock_text) == []


def test_every_dependency_has_an_upper_bound():
    pyproject, _ = _read()
    unbounded = [str(r) for r in direct_requirements(pyproject)
                 if not any(s.operator in ("<", "<=", "==", "~=") for s in r.specifier)]
    assert unbounded == [], f"ranges without an upper bound pick up the next major release: {unbounded}"


def _toy_pyproject(deps, test=()):
    return {"project": {"dependencies": list(deps), "optional-dependencies": {"test": list(test)}},
            "build-system": {"requires": ["setuptools>=68"]}}


_TOY_LOCK = """\
numpy==2.4.6 \\
    --hash=sha256:aaaa
    # via audible-shapes (pyproject.toml), scipy
scipy==1.17.1 \\
    --hash=sha256:bbbb
    # via audible-shapes (pyproject.toml)
setuptools==84.2.1 \\
    --hash=sha256:cccc
    # via torch
"""


def test_the_check_catches_each_kind_of_disagreement():
    assert lock_mismatches(_toy_pyproject(["numpy>=2,<3", "scipy>=1.13,<2"]), _TOY_LOCK) == []
    # a dependency added to pyproject.toml only
    added = lock_mismatches(_toy_pyproject(["numpy>=2,<3", "scipy>=1.13,<2"], test=["ruff>=0.17,<0.18"]), _TOY_LOCK)
    assert added == ["ruff is a dependency in pyproject.toml but not in the lock"]
    # a direct dependency left in the lock after pyproject.toml dropped it
    dropped = lock_mismatches(_toy_pyproject(["numpy>=2,<3"]), _TOY_LOCK)
    assert dropped == ["scipy is in the lock as a direct dependency but not in pyproject.toml"]
    # a pin outside the range
    outside = lock_mismatches(_toy_pyproject(["numpy>=2,<2.4", "scipy>=1.13,<2"]), _TOY_LOCK)
    assert outside == ["numpy==2.4.6 in the lock is outside pyproject.toml's numpy<2.4,>=2"]
    # a package pasted into the lock by hand, without hashes or a reason
    pasted = lock_mismatches(_toy_pyproject(["numpy>=2,<3", "scipy>=1.13,<2"]), _TOY_LOCK + "rich==15.0.0\n")
    assert pasted == ["rich is in the lock but nothing requires it (no '# via' line)", "rich has no hash in the lock"]
    # the build backend missing from the lock
    no_setuptools = _TOY_LOCK[: _TOY_LOCK.index("setuptools")]
    assert lock_mismatches(_toy_pyproject(["numpy>=2,<3", "scipy>=1.13,<2"]), no_setuptools) == [
        "the build requirement setuptools>=68 is not satisfied by the lock (setup.sh builds without isolation)"]
    with pytest.raises(ValueError, match="pinned twice"):
        parse_lock(_TOY_LOCK + _TOY_LOCK)


@pytest.mark.skipif(os.environ.get("AUDIBLE_SHAPES_UNLOCKED") == "1",
                    reason="scripts/check_latest.sh resolves pyproject.toml's ranges without the lock on purpose")
def test_the_installed_environment_is_the_lock():
    _, lock_text = _read()
    wrong = {}
    for name, entry in parse_lock(lock_text).items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = None
        if installed != entry["version"]:
            wrong[name] = (installed, entry["version"])
    assert wrong == {}, f"(installed, locked): run bash scripts/setup.sh: {wrong}"
