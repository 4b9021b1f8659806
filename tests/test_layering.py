"""The package layering, checked from the source with ``ast`` (nothing is imported).

Rules:

* no import cycles among the modules of synth, recordings, av_models and experiments (a package's
  ``__init__`` re-exports count: a cycle through an ``__init__.py`` is a cycle);
* synth/ (the generator) imports none of torch, torchaudio, torchvision, av_models, recordings, experiments;
* av_models/ imports synth only in av_models/data.py (the one module turning clip sources into tensors);
* recordings/ imports neither av_models nor experiments;
* nothing outside experiments/ and tests/ imports experiments or benchmarks.

Every import counts: top-level, inside functions, under ``if TYPE_CHECKING``, and
``importlib.import_module("literal")``. ``from pkg import name`` is an import of the submodule
``pkg.name`` when that file exists, else of ``pkg`` (its ``__init__``).
"""

from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Top-level folders whose ``.py`` files make up the graph.
SCANNED = ("synth", "recordings", "av_models", "experiments", "benchmarks", "scripts", "tests")
#: Packages among which import cycles are not allowed.
LAYERED = ("synth", "recordings", "av_models", "experiments")
#: Top-level names a package must not import.
FORBIDDEN = {
    "synth": ("torch", "torchaudio", "torchvision", "av_models", "recordings", "experiments"),
    "recordings": ("av_models", "experiments"),
}
#: The only av_models module allowed to import synth.
AV_MODELS_DATA = "av_models.data"
#: Packages only experiments/ and tests/ may import.
APPLICATIONS = ("experiments", "benchmarks")
MAY_IMPORT_APPLICATIONS = ("experiments", "tests")


def module_files(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under the scanned folders of ``root``."""
    modules: dict[str, Path] = {}
    for top in SCANNED:
        folder = root / top
        if not folder.is_dir():
            continue
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if not all(part.isidentifier() for part in parts):  # __pycache__ is fine, "my-data" is not a module
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _top(name: str) -> str:
    return name.split(".", 1)[0]


def _literal_import(node: ast.Call) -> str | None:
    """The module of ``importlib.import_module("x")``, ``import_module("x")`` or ``__import__("x")``."""
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if name not in ("import_module", "__import__") or not node.args:
        return None
    first = node.args[0]
    if isinstance(first, ast.Constant) and isinstance(first.value, str) and not first.value.startswith("."):
        return first.value
    return None


def module_imports(tree: ast.AST, module: str, is_package: bool, known: set[str] | dict) -> set[str]:
    """The modules ``tree`` (the source of ``module``) imports, anywhere in it.

    Project modules are resolved (relative imports, ``from pkg import submodule``); other names are
    kept as written (``torch.nn``).
    """
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if node.level - 1 >= len(package):  # kept as written; violations() reports it
                    found.add("." * node.level + (node.module or ""))
                    continue
                base_parts = package[: len(package) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                found.add(submodule if alias.name != "*" and submodule in known else base)
        elif isinstance(node, ast.Call):
            name = _literal_import(node)
            if name:
                found.add(name)
    return found


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the modules it imports, for every module under ``root``'s scanned folders."""
    files = module_files(root)
    graph = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[module] = module_imports(tree, module, path.name == "__init__.py", files)
    return graph


def strongly_connected_components(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm (iterative); edges to names outside ``graph`` are ignored."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(t for t in graph[start] if t in graph)))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, targets = work[-1]
            for target in targets:
                if target not in index:
                    index[target] = low[target] = counter
                    counter += 1
                    stack.append(target)
                    on_stack.add(target)
                    work.append((target, iter(sorted(t for t in graph[target] if t in graph))))
                    break
                if target in on_stack:
                    low[node] = min(low[node], index[target])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    components.append(sorted(component))
    return components


def _cycle_through(graph: dict[str, set[str]], component: list[str]) -> list[str]:
    """A shortest cycle from the component's first module back to itself, staying inside the component."""
    members = set(component)
    start = component[0]
    previous: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for target in sorted(graph[node] & members):
            if target == start:
                path = [node]
                while path[-1] != start:
                    path.append(previous[path[-1]])
                return [*reversed(path), start]
            if target not in previous:
                previous[target] = node
                queue.append(target)
    raise AssertionError(f"no cycle in the component {component}")  # pragma: no cover


def import_cycles(graph: dict[str, set[str]]) -> list[str]:
    """One line per import cycle among the LAYERED packages."""
    layered = {m: {t for t in targets if _top(t) in LAYERED} for m, targets in graph.items() if _top(m) in LAYERED}
    packages = {m for m in graph if any(other.startswith(m + ".") for other in graph)}

    def label(module: str) -> str:
        return f"{module} (__init__)" if module in packages else module

    lines = []
    for component in strongly_connected_components(layered):
        if len(component) < 2:
            continue  # a module "importing itself" is a name resolved to its own package, not a cycle
        cycle = _cycle_through(layered, component)
        line = f"import cycle: {' -> '.join(map(label, cycle))}"
        if len(component) > len(cycle) - 1:  # more modules are tangled than this one cycle shows
            line += f" (the cycle's strongly connected component: {', '.join(component)})"
        lines.append(line)
    return lines


def _rule_breaks(module: str, target: str) -> list[str]:
    top, target_top = _top(module), _top(target)
    reasons = []
    if target.startswith("."):
        reasons.append("a relative import beyond the top-level package")
    if target_top in FORBIDDEN.get(top, ()):
        reasons.append(f"{top}/ must not import {target_top}")
    if top == "av_models" and target_top == "synth" and module != AV_MODELS_DATA:
        reasons.append(f"av_models/ imports synth only in {AV_MODELS_DATA.replace('.', '/')}.py")
    if target_top in APPLICATIONS and top not in MAY_IMPORT_APPLICATIONS and top != target_top:
        reasons.append(f"only {' and '.join(p + '/' for p in MAY_IMPORT_APPLICATIONS)} may import {target_top}")
    return reasons


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Every break of the layering rules in ``graph``, one line each (empty: all is well)."""
    lines = import_cycles(graph)
    for module in sorted(graph):
        for target in sorted(graph[module]):
            reasons = _rule_breaks(module, target)
            if reasons:
                lines.append(f"{module} imports {target}: {'; '.join(reasons)}")
    return lines


# --------------------------------------------------------------------------- the real tree


def test_the_repository_keeps_its_layering():
    graph = import_graph(ROOT)
    for package in LAYERED:
        assert package in graph and any(m.startswith(package + ".") for m in graph), package
    assert "synth.errors" in graph["experiments.cli"]  # the checker sees real imports
    found = violations(graph)
    assert not found, "layering violations:\n" + "\n".join(found)


# --------------------------------------------------------------------------- the checker itself


def _tree(root: Path, files: dict[str, str]) -> Path:
    for relative, source in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source)
    return root


WELL_LAYERED = {
    "synth/__init__.py": "from .cache import memo\n",
    "synth/cache.py": "import numpy as np\n\ndef memo():\n    return np\n",
    "synth/errors.py": "class ConfigError(ValueError):\n    pass\n",
    "synth/geometry/__init__.py": "from .solid import Shape\n",
    "synth/geometry/solid.py": "from ..errors import ConfigError\nfrom synth import cache\n\nclass Shape:\n    pass\n",
    "synth/physics/__init__.py": "",
    "synth/physics/scenes.py": "from synth.geometry import Shape\nfrom synth.geometry.solid import Shape as S\n",
    "recordings/__init__.py": "",
    "recordings/realdata.py": "from synth.errors import ConfigError\n",
    "av_models/__init__.py": "from . import nets\n",
    "av_models/nets.py": "import torch\nfrom torch import nn\n",
    "av_models/data.py": "import torch\nfrom synth.physics import scenes\nfrom recordings import realdata\n",
    "experiments/__init__.py": "",
    "experiments/cli.py": (
        "import importlib\nfrom synth.errors import ConfigError\n\n"
        "def main():\n    importlib.import_module('experiments.train')\n"
    ),
    "experiments/train.py": "from av_models import data\nfrom benchmarks import bench_x\n",
    "benchmarks/bench_x.py": "from av_models.data import thing\nfrom synth.cache import memo\n",
    "tests/test_x.py": "from experiments.cli import main\nfrom benchmarks import bench_x\n",
}


def test_imports_are_resolved(tmp_path):
    graph = import_graph(_tree(tmp_path, WELL_LAYERED))
    assert graph["synth"] == {"synth.cache"}
    assert graph["synth.geometry"] == {"synth.geometry.solid"}
    assert graph["synth.geometry.solid"] == {"synth.errors", "synth.cache"}  # level-2 relative; pkg import name
    assert graph["synth.physics.scenes"] == {"synth.geometry", "synth.geometry.solid"}  # a re-export: the __init__
    assert graph["av_models"] == {"av_models.nets"}
    assert graph["av_models.nets"] == {"torch"}  # "from torch import nn": torch.nn is no project file
    assert graph["experiments.cli"] == {"importlib", "synth.errors", "experiments.train"}  # import_module("...")
    assert graph["tests.test_x"] == {"experiments.cli", "benchmarks.bench_x"}


def test_a_well_layered_tree_has_no_violations(tmp_path):
    assert violations(import_graph(_tree(tmp_path, WELL_LAYERED))) == []


def test_each_rule_reports_its_break(tmp_path):
    bad = {
        **WELL_LAYERED,
        # synth imports torch (inside a function), av_models, recordings, experiments
        "synth/a.py": "def f():\n    import torch.nn\n    from av_models import nets\n",
        "synth/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import torchaudio\n"
                      "from recordings.realdata import x\nimport experiments.cli\n",
        # av_models outside data.py imports synth
        "av_models/x.py": "from synth.cache import memo\n",
        # recordings imports av_models and experiments
        "recordings/r.py": "from av_models import nets\nfrom experiments import cli\n",
        # a relative import reaching above the top-level package
        "recordings/up.py": "from ..av_models import nets\n",
        # a library package imports benchmarks
        "av_models/y.py": "import benchmarks.bench_x\n",
        # a two-module cycle, one side inside a function
        "synth/c1.py": "from . import c2\n",
        "synth/c2.py": "def g():\n    from synth import c1\n",
        # a cycle only through a package __init__ re-export
        "synth/geometry/__init__.py": "from .solid import Shape\n",
        "synth/geometry/solid.py": "from synth.physics.scenes import drop\n",
        "synth/physics/scenes.py": "from synth.geometry import Shape\n",
    }
    found = violations(import_graph(_tree(tmp_path, bad)))
    text = "\n".join(found)
    expected = [
        "synth.a imports torch.nn: synth/ must not import torch",
        "synth.a imports av_models.nets: synth/ must not import av_models",
        "synth.b imports torchaudio: synth/ must not import torchaudio",
        "synth.b imports recordings.realdata: synth/ must not import recordings",
        "synth.b imports experiments.cli: synth/ must not import experiments; only experiments/ and tests/ may "
        "import experiments",
        "av_models.x imports synth.cache: av_models/ imports synth only in av_models/data.py",
        "recordings.r imports av_models.nets: recordings/ must not import av_models",
        "recordings.r imports experiments.cli: recordings/ must not import experiments; only experiments/ and "
        "tests/ may import experiments",
        "av_models.y imports benchmarks.bench_x: only experiments/ and tests/ may import benchmarks",
        "recordings.up imports ..av_models: a relative import beyond the top-level package",
        "import cycle: synth.c1 -> synth.c2 -> synth.c1",
        "import cycle: synth.geometry (__init__) -> synth.geometry.solid -> synth.physics.scenes "
        "-> synth.geometry (__init__)",
    ]
    for line in expected:
        assert line in found, f"{line!r} not reported; got:\n{text}"
    assert len(found) == len(expected), text
    # the rest of the tree (av_models/data.py importing synth, tests importing experiments) stays clean
    assert "av_models.data" not in text and "tests." not in text and "benchmarks.bench_x imports" not in text


def test_cycles_through_several_modules_are_reported_once(tmp_path):
    files = {
        "experiments/__init__.py": "",
        "experiments/a.py": "import experiments.b\n",
        "experiments/b.py": "import experiments.c\n",
        "experiments/c.py": "import experiments.a\nimport experiments.d\n",
        "experiments/d.py": "import experiments.b\n",
        "experiments/e.py": "import experiments.a\n",
    }
    found = violations(import_graph(_tree(tmp_path, files)))
    assert found == ["import cycle: experiments.a -> experiments.b -> experiments.c -> experiments.a "
                     "(the cycle's strongly connected component: experiments.a, experiments.b, experiments.c, "
                     "experiments.d)"]
