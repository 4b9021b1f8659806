"""``audible-shapes validation [--config small|full|PATH] [-o DIR]``: the modal engine against theory and recordings.

(a) FEM against analytic solutions
    Linear-tet FEM frequencies (tetgen meshes at several resolutions, one eigensolve each, no
    cache) against:

    * a free-free bar of square section: Euler–Bernoulli (``cos βL cosh βL = 1``) and Timoshenko
      (shear and rotary inertia; Cowper's shear coefficient), bending pairs;
    * a free solid sphere: Lamb's (1882) exact spheroidal (S_n) and torsional (T_n) modes, each a
      multiplet of 2n + 1 modes;
    * a free square plate: Kirchhoff (thin) and Mindlin (thick: shear and rotary inertia, κ = π²/12)
      plate theory.  Neither has a closed form; both are computed by a Rayleigh–Ritz method
      with products of Legendre polynomials, converged to 5 digits (the Kirchhoff values reproduce
      Leissa's table, λ² = ωa²√(ρh/D) = 13.468, 19.596, 24.270, 34.801 at ν = 0.3).

    The error of a multiplet is that of the mean of its FEM modes; its splitting (max − min over
    the analytic frequency) shows the mesh's anisotropy.  FEM modes are assigned one to one to the
    analytic multiplets' members by frequency and by how much their shapes look like the right kind
    (bending, spheroidal / torsional, flexural; see :func:`_match`).  The references and the
    mode-shape classifiers are in :mod:`synth.sound.analytic`.

(b) Synthesized against real recordings
    A rectangular steel bar (glockenspiel proportions) and a wooden bar (xylophone proportions)
    are modelled, struck and synthesized; the same peak picking runs on the spectra of the
    synthesized clips and of the FluidR3 glockenspiel and xylophone recordings
    (:func:`recordings.realdata.fluidr3_benchmark`; the picking is :mod:`synth.sound.partials`), and the
    ratios of the first partials f_k / f_1 are compared.  A modelled bar is scaled (ratios do not depend
    on scale) so that its first bending mode equals the measured fundamental of the plotted note.  The
    bars are plain: a xylophone bar is undercut to tune its second partial to 3 f_1, which a plain bar
    (≈ 2.7 f_1) does not do.

Outputs in ``-o DIR`` (default ``experiments/results/validation/``): ``results.md`` (tables),
``results.json``, ``convergence.png`` (error against DOFs, log-log, per case), ``spectra.png``
(real against synthesized spectra, partials marked), ``config.yaml`` (the resolved config) and
``command.txt`` (the exact command).  Configs: ``configs/experiments/validation_{small,full}.yaml``;
``small`` runs in about 40 s on 2 cores (one BLAS thread), ``full`` refines every mesh (about 12 minutes;
its finest meshes reach 0.1-0.3 % of the references once extrapolated).
"""

from __future__ import annotations

import dataclasses
import io
import math
import shlex
import sys
import tempfile
import time
import warnings
from pathlib import Path
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from synth.config import CONFIG_DIR, bundled_config_path, check_int, check_range, from_mapping, load_yaml
from synth.errors import ConfigError
from synth.sound.analytic import (
    _out_of_plane_fraction,
    _radial_fraction,
    classify_bar_modes,
    euler_bernoulli_free_free_hz,
    kirchhoff_plate_lambda2,
    lamb_sphere_multiplets,
    mindlin_plate_lambda2,
    timoshenko_free_free_hz,
)
from synth.sound.partials import PeakPicking, pick_partials, spectrum_db

from .runs import write_run_folder

__all__ = [
    "ValidationConfig", "FEMConfig", "BarCase", "SphereCase", "PlateCase", "ModelBar", "InstrumentComparison",
    "RecordingsConfig", "load_validation_config", "run_validation", "register", "RESULTS_DIR", "CASES",
]

CASES = ("bar", "sphere", "plate")
EXPERIMENT_DIR = CONFIG_DIR / "experiments"
RESULTS_DIR = Path(__file__).resolve().parent / "results" / "validation"
#: A measured partial counts as a modelled bending mode's partner when their ratios to f1 agree within this.
BENDING_MATCH = 0.06


# ============================================================================================ configs

def _tuple_of(owner: str, name: str, value: Any, *, kind=float, low=None, high=None, low_inclusive=True,
              nonempty=True) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ConfigError(f"'{name}' of {owner} must be a list; got {value!r}")
    out = []
    for item in value:
        if kind is int:
            if isinstance(item, bool) or not isinstance(item, (int, np.integer)):
                raise ConfigError(f"'{name}' of {owner} must hold integers; got {item!r}")
            check_range(owner, name, item, low=low, high=high, low_inclusive=low_inclusive)
            out.append(int(item))
        else:
            out.append(check_range(owner, name, item, low=low, high=high, low_inclusive=low_inclusive))
    if nonempty and not out:
        raise ConfigError(f"'{name}' of {owner} must not be empty")
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class BarCase:
    """Free-free bar of square section ``thickness_m`` along x, against beam theory."""

    length_m: float = 0.4
    thickness_m: float = 0.02
    #: tetgen resolutions (edge length / bbox diagonal), coarse to fine
    resolutions: tuple[float, ...] = (0.05, 0.035, 0.025, 0.0175)
    #: bending pairs compared (each bending frequency of a square bar is a pair)
    n_bending: int = 3

    def __post_init__(self) -> None:
        owner = "BarCase"
        check_range(owner, "length_m", self.length_m, low=0, low_inclusive=False)
        check_range(owner, "thickness_m", self.thickness_m, low=0, high=self.length_m / 4, low_inclusive=False)
        object.__setattr__(self, "resolutions", _tuple_of(owner, "resolutions", self.resolutions, low=0, high=1,
                                                          low_inclusive=False))
        object.__setattr__(self, "n_bending", check_int(owner, "n_bending", self.n_bending))


@dataclasses.dataclass(frozen=True)
class SphereCase:
    """Free solid sphere of ``radius_m``, against Lamb's solution."""

    radius_m: float = 0.1
    resolutions: tuple[float, ...] = (0.14, 0.1, 0.07)
    #: the lowest multiplets compared (T2, S2, S1, T3, S3, ... by frequency)
    n_multiplets: int = 5

    def __post_init__(self) -> None:
        owner = "SphereCase"
        check_range(owner, "radius_m", self.radius_m, low=0, low_inclusive=False)
        object.__setattr__(self, "resolutions", _tuple_of(owner, "resolutions", self.resolutions, low=0, high=1,
                                                          low_inclusive=False))
        object.__setattr__(self, "n_multiplets", check_int(owner, "n_multiplets", self.n_multiplets))


@dataclasses.dataclass(frozen=True)
class PlateCase:
    """Free square plate ``side_m`` x ``side_m`` x ``thickness_m``, against Kirchhoff and Mindlin plate theory."""

    side_m: float = 0.5
    thickness_m: float = 0.025
    resolutions: tuple[float, ...] = (0.035, 0.025, 0.018)
    #: the first flexural modes compared (the fourth and fifth are a degenerate pair)
    n_modes: int = 5

    def __post_init__(self) -> None:
        owner = "PlateCase"
        check_range(owner, "side_m", self.side_m, low=0, low_inclusive=False)
        check_range(owner, "thickness_m", self.thickness_m, low=0, high=self.side_m / 4, low_inclusive=False)
        object.__setattr__(self, "resolutions", _tuple_of(owner, "resolutions", self.resolutions, low=0, high=1,
                                                          low_inclusive=False))
        object.__setattr__(self, "n_modes", check_int(owner, "n_modes", self.n_modes))


@dataclasses.dataclass(frozen=True)
class FEMConfig:
    """Part (a): which analytic cases, in which material, meshed by which backend."""

    cases: tuple[str, ...] = CASES
    material: str = "steel"
    backend: str = "tetgen"
    #: 1: linear (4-node) tets, 2: quadratic (10-node) tets over the same meshes
    tet_order: int = 1
    #: The cases also solved at the default preset's resolution with both tet orders (section a′); [] for none.
    at_default_cases: tuple[str, ...] = CASES
    bar: BarCase = dataclasses.field(default_factory=BarCase)
    sphere: SphereCase = dataclasses.field(default_factory=SphereCase)
    plate: PlateCase = dataclasses.field(default_factory=PlateCase)

    def __post_init__(self) -> None:
        from synth.materials import get_material
        from synth.geometry.tetmesh import BACKENDS

        cases = tuple(self.cases) if isinstance(self.cases, Sequence) and not isinstance(self.cases, str) else None
        if cases is None or any(c not in CASES for c in cases) or len(set(cases)) != len(cases):
            raise ConfigError(f"'cases' of FEMConfig must be a list of distinct {', '.join(CASES)}; got {self.cases!r}")
        object.__setattr__(self, "cases", cases)
        at_default = (tuple(self.at_default_cases) if isinstance(self.at_default_cases, Sequence)
                      and not isinstance(self.at_default_cases, str) else None)
        if at_default is None or any(c not in cases for c in at_default):
            raise ConfigError(f"'at_default_cases' of FEMConfig must be a list of cases among {list(cases)}; "
                              f"got {self.at_default_cases!r}")
        object.__setattr__(self, "at_default_cases", at_default)
        if self.backend not in BACKENDS:
            raise ConfigError(f"'backend' of FEMConfig must be one of {BACKENDS}; got {self.backend!r}")
        if isinstance(self.tet_order, bool) or self.tet_order not in (1, 2):
            raise ConfigError(f"'tet_order' of FEMConfig must be 1 or 2; got {self.tet_order!r}")
        try:
            get_material(self.material)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"'material' of FEMConfig: {exc}") from None


@dataclasses.dataclass(frozen=True)
class ModelBar:
    """A rectangular bar (length along x, width y, thickness z) of ``material``, struck on its top face."""

    material: str
    length_m: float
    width_m: float
    thickness_m: float
    resolution: float = 0.015
    #: strike point on the top face, as fractions of the half length and half width from the centre
    strike: tuple[float, float] = (0.15, 0.3)
    contact_duration_s: float = 1e-4
    mode_budget: int = 80

    def __post_init__(self) -> None:
        from synth.materials import get_material

        owner = "ModelBar"
        try:
            get_material(self.material)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"'material' of {owner}: {exc}") from None
        for name in ("length_m", "width_m", "thickness_m"):
            check_range(owner, name, getattr(self, name), low=0, low_inclusive=False)
        check_range(owner, "resolution", self.resolution, low=0, high=1, low_inclusive=False)
        strike = _tuple_of(owner, "strike", self.strike, low=-1, high=1)
        if len(strike) != 2:
            raise ConfigError(f"'strike' of {owner} must be [x, y] (fractions of the half length and width); got {self.strike!r}")
        object.__setattr__(self, "strike", strike)
        check_range(owner, "contact_duration_s", self.contact_duration_s, low=0)
        object.__setattr__(self, "mode_budget", check_int(owner, "mode_budget", self.mode_budget))


@dataclasses.dataclass(frozen=True)
class InstrumentComparison:
    """One FluidR3 instrument (manifest group) against one modelled bar."""

    group: str
    #: sample root keys (MIDI) of the recordings analysed; the first is plotted and sets the bar's scale
    notes: tuple[int, ...]
    bar: ModelBar

    def __post_init__(self) -> None:
        object.__setattr__(self, "notes", _tuple_of(f"InstrumentComparison '{self.group}'", "notes", self.notes,
                                                    kind=int, low=0, high=127))


@dataclasses.dataclass(frozen=True)
class RecordingsConfig:
    """Part (b): FluidR3 recordings against modelled bars."""

    enabled: bool = True
    soundfont: str = "/usr/share/sounds/sf2/FluidR3_GM.sf2"
    #: the FluidR3 glockenspiel recordings are looped (their decay is cut short); partial ratios need only the attack
    include_looped: bool = True
    sample_rate_hz: int = 44_100
    duration_s: float = 1.0
    peaks: PeakPicking = dataclasses.field(default_factory=PeakPicking)
    instruments: tuple[InstrumentComparison, ...] = ()

    def __post_init__(self) -> None:
        owner = "RecordingsConfig"
        for name in ("enabled", "include_looped"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"'{name}' of {owner} must be true or false; got {getattr(self, name)!r}")
        object.__setattr__(self, "sample_rate_hz", check_int(owner, "sample_rate_hz", self.sample_rate_hz, low=8000))
        check_range(owner, "duration_s", self.duration_s, low=0, low_inclusive=False)
        if self.enabled and not self.instruments:
            raise ConfigError(f"'instruments' of {owner} must name at least one instrument when enabled")


@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """The whole validation run (``configs/experiments/validation_{small,full}.yaml``)."""

    name: str
    description: str = ""
    fem: FEMConfig = dataclasses.field(default_factory=FEMConfig)
    recordings: RecordingsConfig = dataclasses.field(default_factory=lambda: RecordingsConfig(enabled=False))


def _nested(cls, data: Any, path: str, children: Mapping[str, Callable[[Any, str], Any]], **fixed: Any):
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"'{path}' must be a mapping; got {type(data).__name__}")
    data = dict(data)
    extra = {key: build(data.pop(key), f"{path}.{key}") for key, build in children.items() if key in data}
    return from_mapping(cls, data, path=path, extra={**fixed, **extra})


def _model_bar(data, path):
    return _nested(ModelBar, data, path, {})


def _instruments(data, path):
    if not isinstance(data, Mapping) or not data:
        raise ConfigError(f"'{path}' must map FluidR3 groups (glockenspiel, xylophone) to notes and a bar")
    return tuple(_nested(InstrumentComparison, spec, f"{path}.{group}", {"bar": _model_bar}, group=str(group))
                 for group, spec in data.items())


def config_from_mapping(data: Mapping[str, Any], *, name: str) -> ValidationConfig:
    """Build a :class:`ValidationConfig` from a YAML mapping; unknown keys raise ConfigError with their dotted path."""
    fem = lambda d, p: _nested(FEMConfig, d, p, {  # noqa: E731
        "bar": lambda x, q: _nested(BarCase, x, q, {}),
        "sphere": lambda x, q: _nested(SphereCase, x, q, {}),
        "plate": lambda x, q: _nested(PlateCase, x, q, {})})
    recordings = lambda d, p: _nested(RecordingsConfig, d, p, {  # noqa: E731
        "peaks": lambda x, q: _nested(PeakPicking, x, q, {}), "instruments": _instruments})
    if not isinstance(data, Mapping):
        raise ConfigError(f"'{name}' must be a mapping; got {type(data).__name__}")
    data = dict(data)
    data.setdefault("name", name)
    if "recordings" not in data:
        data["recordings"] = {"enabled": False}
    return _nested(ValidationConfig, data, name, {"fem": fem, "recordings": recordings})


def load_validation_config(config: str | Path = "small") -> ValidationConfig:
    """``small``, ``full`` (``configs/experiments/validation_<name>.yaml``) or a YAML path."""
    candidate = Path(config)
    path = candidate if candidate.is_file() else bundled_config_path(f"validation_{config}", EXPERIMENT_DIR,
                                                                     "validation config")
    data = load_yaml(path) or {}
    return config_from_mapping(data, name=path.stem.removeprefix("validation_"))


# ============================================================================================ part (a): FEM runs

def _solve(mesh, material, n_modes: int, order: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Elastic frequencies (Hz, ascending) and mode shapes of ``mesh`` (metres) in ``material``; no cache.
    With ``order`` 2 the shapes are over every node (corners first)."""
    from synth.sound.modal import reference_modes

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref, _ = reference_modes(mesh, poisson_ratio=material.poisson_ratio, max_modes=n_modes, cache=False,
                                 order=order)
    if ref.rigid_modes_dropped != 6:
        raise RuntimeError(f"expected 6 rigid modes, found {ref.rigid_modes_dropped}")
    diagonal = float(np.linalg.norm(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)))  # the reference length
    omega2 = np.maximum(ref.eigenvalues, 0.0) * material.youngs_modulus_pa / (material.density_kg_m3 * diagonal**2)
    return np.sqrt(omega2) / (2 * math.pi), ref.mode_shapes


def _match(references: list[dict], fem_hz: np.ndarray, membership: Mapping[str, np.ndarray],
           *, strict: bool = True) -> list[dict] | None:
    """Assign FEM modes to the reference multiplets' members (each multiplet of size m is m slots).

    ``membership[kind]`` (n_modes,) in [0, 1] says how much each FEM mode looks like that kind (from its
    shape).  One-to-one assignment (``scipy.optimize.linear_sum_assignment``) minimizing
    ``|log(f_FEM / f_ref)| + 2 (1 - membership)``.  With ``strict``, None when a slot got a mode of
    membership < 0.5 (too few modes of that kind were solved, or coarse-mesh modes that mix kinds);
    otherwise each row records the smallest membership of its members (``min_membership``).
    """
    from scipy.optimize import linear_sum_assignment

    slots = [i for i, ref in enumerate(references) for _ in range(ref["multiplicity"])]
    if len(slots) > len(fem_hz):
        return None
    cost = np.empty((len(slots), len(fem_hz)))
    for row, i in enumerate(slots):
        ref = references[i]
        cost[row] = np.abs(np.log(fem_hz / ref["hz"])) + 2.0 * (1.0 - membership[ref["kind"]])
    rows_, cols = linear_sum_assignment(cost)
    assigned: dict[int, list[int]] = {}
    for row, col in zip(rows_, cols):
        if strict and membership[references[slots[row]]["kind"]][col] < 0.5:
            return None
        assigned.setdefault(slots[row], []).append(int(col))
    out = []
    for i, ref in enumerate(references):
        members = sorted(float(fem_hz[c]) for c in assigned[i])
        mean = float(np.mean(members))
        out.append({**ref, "fem_hz": mean, "fem_members_hz": members, "error_pct": 100.0 * (mean / ref["hz"] - 1.0),
                    "split_pct": 100.0 * (max(members) - min(members)) / ref["hz"],
                    "min_membership": float(min(membership[ref["kind"]][c] for c in assigned[i]))})
    return out


def _fem_case(case: str, surface_for: Callable[[float], Any], resolutions, references: list[dict], material, backend,
              classify: Callable, n_start: int, progress, order: int = 1) -> list[dict]:
    from synth.geometry.quadratic import as_order
    from synth.geometry.tetmesh import tetrahedralize

    runs = []
    for resolution in resolutions:
        t0 = time.perf_counter()
        surface = surface_for(resolution)
        mesh = tetrahedralize(surface, backend=backend, resolution=float(resolution), cache=False)
        nodes = as_order(mesh, order).vertices
        n_modes, rows = n_start, None
        while rows is None:
            fem_hz, shapes = _solve(mesh, material, n_modes, order)
            # more modes help only while the solved band ends near the references (coarse FEM is up to ~40 %
            # stiff); beyond that, a poor match means modes of different kinds mix on a coarse mesh
            covered = fem_hz.max() >= 1.5 * max(r["hz"] for r in references)
            last_try = covered or n_modes >= 8 * n_start or len(fem_hz) >= 3 * len(nodes) - 6
            rows = _match(references, fem_hz, classify(nodes, shapes), strict=not last_try)
            if rows is None:
                n_modes *= 2
            elif len(fem_hz) < sum(r["multiplicity"] for r in references):
                raise RuntimeError(f"{case}: the mesh at resolution {resolution:g} has too few modes")
        diagonal = float(np.linalg.norm(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)))
        run = {"resolution": float(resolution), "edge_m": float(resolution) * diagonal, "n_tets": int(mesh.n_tets),
               "tet_order": int(order), "n_vertices": int(mesh.n_vertices), "n_dofs": int(3 * len(nodes)),
               "n_modes_solved": int(n_modes),
               "seconds": time.perf_counter() - t0, "modes": rows}
        progress(f"{case}: resolution {resolution:g}: {run['n_tets']} tets, {run['n_dofs']} DOFs, "
                 "errors " + ", ".join(f"{r['error_pct']:+.2f}%" for r in rows) + f" ({run['seconds']:.1f} s)")
        runs.append(run)
    return runs


#: What the default preset must reach at its own resolution (issue 19): the first modes compared per case, and
#: the largest |error| %: Lamb's T2, S2, S1; the bar's first three bending pairs; the plate's first modes.
DEFAULT_ACCEPTANCE = {"sphere": (3, 1.0), "bar": (3, 1.0), "plate": (5, 2.0)}


def _at_default_resolution(fem: "FEMConfig", builders: Mapping[str, tuple], material, progress) -> list[dict]:
    """Each analytic case at the default preset's ``tet_resolution``, with linear and with quadratic tets."""
    from synth.presets import load_preset

    default = load_preset("default")
    rows = []
    for case in fem.at_default_cases:
        build, case_config = builders[case]
        single = dataclasses.replace(case_config, resolutions=(default.tet_resolution,))
        by_order, result = {}, None
        for order in (1, 2):
            progress(f"{case} at the default resolution {default.tet_resolution:g}, tet order {order}")
            result = build(single, material, fem.backend, lambda message: None, order)
            by_order[order] = result["runs"][0]
        n_checked, limit = DEFAULT_ACCEPTANCE[case]
        checked = [abs(m["error_pct"]) for m in by_order[default.tet_order]["modes"][:n_checked]]
        rows.append({
            "case": case, "title": result["title"], "resolution": default.tet_resolution,
            "default_order": default.tet_order, "labels": [r["label"] for r in result["references"]],
            "analytic_hz": [r["hz"] for r in result["references"]],
            "orders": {str(o): {"n_dofs": r["n_dofs"], "seconds": r["seconds"],
                                "error_pct": [m["error_pct"] for m in r["modes"]]} for o, r in by_order.items()},
            "acceptance": {"modes": n_checked, "limit_pct": limit, "worst_pct": max(checked), "met": max(checked) <= limit},
        })
    return rows


def _extrapolate(runs: list[dict]) -> list[float | None]:
    """Per reference row: the error (%) of the FEM frequency extrapolated to zero edge length from the two finest
    meshes, assuming error ∝ edge² (linear tets; edge⁴ for quadratic ones); an estimate of what remains once the
    mesh is fine (the theory's own error, and the faceting of curved surfaces), valid only in the asymptotic range."""
    if len(runs) < 2:
        return [None] * len(runs[0]["modes"]) if runs else []
    fine, coarse = sorted(runs, key=lambda r: r["edge_m"])[:2]
    ratio = (coarse["edge_m"] / fine["edge_m"]) ** (2 * fine.get("tet_order", 1))
    out = []
    for m_fine, m_coarse in zip(fine["modes"], coarse["modes"]):
        f = m_fine["fem_hz"] + (m_fine["fem_hz"] - m_coarse["fem_hz"]) / (ratio - 1.0)
        out.append(100.0 * (f / m_fine["hz"] - 1.0))
    return out


def _bar_case(config: BarCase, material, backend, progress, order: int = 1) -> dict:
    import trimesh

    length, t = config.length_m, config.thickness_m
    eb = euler_bernoulli_free_free_hz(material.youngs_modulus_pa, material.density_kg_m3, length, t, config.n_bending)
    timo = timoshenko_free_free_hz(material.youngs_modulus_pa, material.poisson_ratio, material.density_kg_m3, length, t,
                                   config.n_bending)
    references = [{"label": f"bending {i + 1} (pair)", "kind": "bending", "multiplicity": 2, "hz": float(timo[i]),
                   "euler_bernoulli_hz": float(eb[i]), "timoshenko_hz": float(timo[i])} for i in range(config.n_bending)]

    def classify(vertices, shapes):
        _, fractions = classify_bar_modes(vertices, shapes)
        return {"bending": np.clip(fractions[:, 0] + fractions[:, 1], 0.0, 1.0)}

    surface = trimesh.creation.box(extents=(length, t, t))
    runs = _fem_case("bar", lambda r: surface, config.resolutions, references, material, backend, classify,
                     2 * config.n_bending + 12, progress, order)
    return {"case": "bar", "title": f"free-free bar {length * 1000:g} x {t * 1000:g} x {t * 1000:g} mm "
                                     f"({material.name}, L/h = {length / t:g})",
            "reference": "Timoshenko beam (Cowper shear coefficient); Euler–Bernoulli alongside",
            "characteristic_m": t, "characteristic_name": "h", "references": references, "runs": runs,
            "parameters": dataclasses.asdict(config)}


def _icosphere_subdivisions(radius_m: float, edge_m: float) -> int:
    """Icosphere subdivisions whose surface edges (≈ 1.05 R / 2^s) are at most the tet edge length."""
    return int(np.clip(math.ceil(math.log2(1.0515 * radius_m / edge_m)), 1, 6))


def _sphere_case(config: SphereCase, material, backend, progress, order: int = 1) -> dict:
    import trimesh

    radius = config.radius_m
    c_t = math.sqrt(material.youngs_modulus_pa / (2 * (1 + material.poisson_ratio)) / material.density_kg_m3)
    multiplets = lamb_sphere_multiplets(material.poisson_ratio, config.n_multiplets)
    references = [{"label": m["label"], "kind": m["kind"], "multiplicity": m["multiplicity"], "eta": m["eta"],
                   "hz": m["eta"] * c_t / (2 * math.pi * radius)} for m in multiplets]
    diagonal = 2 * math.sqrt(3) * radius

    def surface_for(resolution):
        s = _icosphere_subdivisions(radius, resolution * diagonal)
        return trimesh.creation.icosphere(subdivisions=s, radius=radius)

    def classify(vertices, shapes):
        # torsional modes have no radial displacement; the lowest spheroidal ones (S1) keep about 20 % radial energy
        spheroidal = np.clip(_radial_fraction(vertices, shapes) / 0.1, 0.0, 1.0)
        return {"S": spheroidal, "T": 1.0 - spheroidal}

    n_start = sum(r["multiplicity"] for r in references) + 12
    runs = _fem_case("sphere", surface_for, config.resolutions, references, material, backend, classify, n_start,
                     progress, order)
    for run in runs:
        run["icosphere_subdivisions"] = _icosphere_subdivisions(radius, run["edge_m"])
    return {"case": "sphere", "title": f"free sphere, radius {radius * 1000:g} mm ({material.name}, "
                                        f"ν = {material.poisson_ratio:g})",
            "reference": "Lamb (1882): spheroidal S_n and torsional T_n multiplets (2n + 1 modes each)",
            "characteristic_m": radius, "characteristic_name": "R", "references": references, "runs": runs,
            "parameters": dataclasses.asdict(config)}


def _group_multiplets(values: np.ndarray, rtol: float = 1e-6) -> list[tuple[float, int]]:
    groups: list[list[float]] = []
    for v in values:
        if groups and abs(v - groups[-1][0]) <= rtol * v:
            groups[-1].append(float(v))
        else:
            groups.append([float(v)])
    return [(float(np.mean(g)), len(g)) for g in groups]


def _plate_case(config: PlateCase, material, backend, progress, order: int = 1) -> dict:
    import trimesh

    a, h, nu = config.side_m, config.thickness_m, material.poisson_ratio
    n = config.n_modes
    kirchhoff = kirchhoff_plate_lambda2(nu, n + 4)
    mindlin = mindlin_plate_lambda2(nu, h / a, n + 4, n_terms=20)
    d = material.youngs_modulus_pa * h**3 / (12 * (1 - nu**2))
    to_hz = math.sqrt(d / (material.density_kg_m3 * h)) / (2 * math.pi * a**2)
    groups_k = _group_multiplets(kirchhoff, rtol=1e-5)
    groups_m = _group_multiplets(mindlin, rtol=1e-5)
    references, count = [], 0
    for i, (lam_m, mult) in enumerate(groups_m):
        if count >= n:
            break
        # Kirchhoff alongside, where the two theories order their multiplets alike
        lam_k = groups_k[i][0] if i < len(groups_k) and groups_k[i][1] == mult else float("nan")
        label = f"flexural {count + 1}" + (f"-{count + mult}" if mult > 1 else "")
        references.append({"label": label, "kind": "flexural", "multiplicity": mult, "hz": lam_m * to_hz,
                           "kirchhoff_hz": lam_k * to_hz, "mindlin_hz": lam_m * to_hz, "kirchhoff_lambda2": lam_k,
                           "mindlin_lambda2": lam_m})
        count += mult

    def classify(vertices, shapes):
        return {"flexural": _out_of_plane_fraction(shapes)}

    surface = trimesh.creation.box(extents=(a, a, h))
    runs = _fem_case("plate", lambda r: surface, config.resolutions, references, material, backend, classify,
                     count + 12, progress, order)
    return {"case": "plate", "title": f"free square plate {a * 1000:g} x {a * 1000:g} x {h * 1000:g} mm "
                                       f"({material.name}, h/a = {h / a:g}, ν = {nu:g})",
            "reference": "Mindlin plate (κ = π²/12, Ritz); Kirchhoff alongside (Ritz, = Leissa's table at ν = 0.3)",
            "characteristic_m": h, "characteristic_name": "h", "references": references, "runs": runs,
            "parameters": dataclasses.asdict(config)}


# ============================================================================================ part (b): recordings

def _midi_hz(key: int) -> float:
    return 440.0 * 2 ** ((key - 69) / 12)


def _bar_model(bar: ModelBar, target_f1_hz: float, sample_rate_hz: int, cache_dir: Path):
    """The bar's modal model scaled so that its first bending mode is ``target_f1_hz``; mode types alongside."""
    import trimesh

    from synth.sound.modal import modal_model
    from synth.geometry.tetmesh import tetrahedralize

    surface = trimesh.creation.box(extents=(bar.length_m, bar.width_m, bar.thickness_m))
    mesh = tetrahedralize(surface, resolution=bar.resolution, cache=False)
    diagonal = float(np.linalg.norm([bar.length_m, bar.width_m, bar.thickness_m]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # every mode up to the budget, whatever its frequency (the band is applied after scaling)
        nominal = modal_model(mesh, bar.material, mode_budget=bar.mode_budget, min_freq_hz=0.0, max_freq_hz=1e9,
                              sample_rate_hz=2e9, cache=True, cache_dir=cache_dir)
    nominal_labels, _ = classify_bar_modes(nominal.vertices, nominal.mode_shapes)
    if "B" not in nominal_labels:
        raise RuntimeError(f"no bending mode among the first {bar.mode_budget} modes of the {bar.material} bar")
    f_bending_1 = float(nominal.frequencies_hz[nominal_labels.index("B")])
    size = diagonal * f_bending_1 / target_f1_hz
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = modal_model(mesh, bar.material, size_m=size, mode_budget=bar.mode_budget,
                            sample_rate_hz=sample_rate_hz, cache=True, cache_dir=cache_dir)
    labels, _ = classify_bar_modes(model.vertices, model.mode_shapes)
    return model, labels, nominal.frequencies_hz / f_bending_1, nominal_labels, size / diagonal, mesh


def _strike(model, bar: ModelBar, scale: float, duration_s: float, sample_rate_hz: int) -> np.ndarray:
    from synth.sound.audio import Impact, synthesize_impacts

    sx, sy = bar.strike
    centre = (model.vertices.min(axis=0) + model.vertices.max(axis=0)) / 2
    point = centre + scale * np.array([sx * bar.length_m / 2, sy * bar.width_m / 2, bar.thickness_m / 2])
    impact = Impact(time_s=0.0, impulse_ns=1e-3, point=tuple(point), direction=(0.0, 0.0, -1.0),
                    contact_duration_s=bar.contact_duration_s)
    clip = synthesize_impacts(model, [impact], sample_rate_hz=sample_rate_hz, duration_s=duration_s)
    return np.asarray(clip.samples, dtype=np.float64).ravel()


def _bar_theory_ratios(bar: ModelBar, n: int = 3) -> dict:
    from synth.materials import get_material

    m = get_material(bar.material)
    eb = euler_bernoulli_free_free_hz(m.youngs_modulus_pa, m.density_kg_m3, bar.length_m, bar.thickness_m, n)
    timo = timoshenko_free_free_hz(m.youngs_modulus_pa, m.poisson_ratio, m.density_kg_m3, bar.length_m,
                                   bar.thickness_m, n)
    return {"euler_bernoulli": (eb / eb[0]).tolist(), "timoshenko": (timo / timo[0]).tolist()}


#: Partials per recording whose decay times (T60) the validation lists (the acceptance of issue 19: the first three).
N_DECAY_PARTIALS = 3


def _decay_times(model, recordings, progress, group: str) -> list[dict]:
    """T60 of each recording's first partials: measured, with the material's table damping, and fitted
    (:func:`synth.sound.calibration.calibrate`: Rayleigh and the best of its damping models) on the modelled bar."""
    from synth.errors import AudioError
    from synth.sound.calibration import calibrate

    rows = []
    for key, name, samples, rate in recordings:
        try:
            fit = calibrate(samples, rate, model)
        except AudioError as exc:
            rows.append({"root_key": key, "sample_name": name, "error": str(exc)})
            continue
        best = fit["best_damping_model"]
        partials = sorted(fit["partials"], key=lambda p: p["measured_hz"])[:N_DECAY_PARTIALS]
        rows.append({"root_key": key, "sample_name": name, "best_model": best, "partials": [
            {"hz": p["measured_hz"], "measured_t60_s": p["measured_t60_s"], "table_t60_s": p["table_t60_s"],
             "rayleigh_t60_s": p["fitted_t60_s_by_model"]["rayleigh"], "best_t60_s": p["fitted_t60_s_by_model"][best]}
            for p in partials]})
        progress(f"{group} {name or key}: T60 of the first partials " + ", ".join(
            f"{p['measured_t60_s']:.2f} s (table {p['table_t60_s']:.2f}, fitted {p['fitted_t60_s_by_model'][best]:.2f})"
            for p in partials))
    return rows


def _recordings_part(config: RecordingsConfig, work: Path, progress) -> dict:
    import soundfile

    from recordings.realdata import FLUIDR3_INSTRUMENTS, fluidr3_benchmark

    groups = [c.group for c in config.instruments]
    instruments = [i for i in FLUIDR3_INSTRUMENTS if i.group in groups]
    missing = sorted(set(groups) - {i.group for i in instruments})
    if missing:
        raise ConfigError(f"recordings.instruments: {missing} are not FluidR3 instruments "
                          f"({', '.join(sorted({i.group for i in FLUIDR3_INSTRUMENTS}))})")
    report = fluidr3_benchmark(work / "fluidr3", soundfont_path=config.soundfont, include_looped=config.include_looped,
                               instruments=instruments)
    clips = report.clips
    out = []
    for comparison in config.instruments:
        available = {int(c.extra["root_key"]): c for c in clips if c.group == comparison.group}
        unknown = [k for k in comparison.notes if k not in available]
        if unknown:
            raise ConfigError(f"recordings.instruments.{comparison.group}.notes: no recording with root key "
                              f"{unknown}; available: {sorted(available)}")
        measured, mono_recordings = [], []
        for key in comparison.notes:
            clip = available[key]
            samples, rate = soundfile.read(str(clip.path), dtype="float64", always_2d=True)
            mono_recordings.append((key, clip.extra.get("sample_name", ""), samples.mean(axis=1), rate))
            freqs, db = spectrum_db(samples.mean(axis=1), rate, window_s=config.peaks.window_s)
            partials = pick_partials(freqs, db, f1_guess_hz=_midi_hz(key), peaks=config.peaks)
            measured.append({"root_key": key, "sample_name": clip.extra.get("sample_name", ""),
                             "looped": bool(clip.looped), "partials": partials,
                             "spectrum": (freqs, db)})
            progress(f"{comparison.group} {clip.extra.get('sample_name', key)}: f1 {partials[0]['hz']:.1f} Hz, ratios "
                     + ", ".join(f"{p['ratio']:.3f}" for p in partials[1:]))
        f1 = measured[0]["partials"][0]["hz"]
        t0 = time.perf_counter()
        model, labels, nominal_ratios, nominal_labels, scale, mesh = _bar_model(comparison.bar, f1, config.sample_rate_hz,
                                                                                work / "cache")
        samples = _strike(model, comparison.bar, scale, config.duration_s, config.sample_rate_hz)
        freqs, db = spectrum_db(samples, config.sample_rate_hz, window_s=config.peaks.window_s)
        partials = pick_partials(freqs, db, f1_guess_hz=f1, peaks=config.peaks)
        for p in partials:  # the type of the nearest mode
            i = int(np.argmin(np.abs(model.frequencies_hz - p["hz"])))
            p["mode"] = labels[i]
            p["mode_hz"] = float(model.frequencies_hz[i])
        bending = [float(r) for r, lab in zip(nominal_ratios, nominal_labels) if lab == "B"]
        modes_below = [{"ratio": float(r), "type": lab} for r, lab in zip(nominal_ratios, nominal_labels)
                       if r <= 1.05 * max(p["ratio"] for p in partials)]
        progress(f"{comparison.group} model ({comparison.bar.material} bar, {mesh.n_tets} tets, "
                 f"{time.perf_counter() - t0:.1f} s): ratios " + ", ".join(f"{p['ratio']:.3f}{p['mode']}" for p in partials[1:]))
        decays = _decay_times(model, mono_recordings, progress, comparison.group)
        out.append({
            "group": comparison.group, "bar": dataclasses.asdict(comparison.bar), "measured": measured,
            "decay_times": decays,
            "summary": _summary(measured, partials, bending),
            "model": {"partials": partials, "spectrum": (freqs, db), "bending_ratios": bending[:4],
                      "modes": modes_below, "theory_ratios": _bar_theory_ratios(comparison.bar),
                      "scale": scale, "length_m": comparison.bar.length_m * scale, "n_tets": int(mesh.n_tets),
                      "f1_hz": f1, "plotted_root_key": comparison.notes[0]},
        })
    return {"instruments": out}


# ============================================================================================ outputs

def _fmt(value: float | None, spec: str = ".3f") -> str:
    return "–" if value is None or not math.isfinite(value) else format(value, spec)


def _fem_markdown(case: dict) -> list[str]:
    runs = case["runs"]
    name = case["characteristic_name"]
    order = runs[0].get("tet_order", 1) if runs else 1
    kind = "quadratic (10-node)" if order == 2 else "linear (4-node)"
    lines = [f"### {case['title']}", "", f"Reference: {case['reference']}. FEM: {kind} tets.", "",
             "| resolution | edge (mm) | edge / " + name + " | tets | DOFs | time (s) |", "|---:|---:|---:|---:|---:|---:|"]
    for r in runs:
        lines.append(f"| {r['resolution']:g} | {1000 * r['edge_m']:.2f} | {r['edge_m'] / case['characteristic_m']:.2f} | "
                     f"{r['n_tets']} | {r['n_dofs']} | {r['seconds']:.1f} |")
    lines.append("")
    extra = [k for k in ("euler_bernoulli_hz", "kirchhoff_hz") if k in case["references"][0]]
    extra_names = {"euler_bernoulli_hz": "Euler–Bernoulli Hz", "kirchhoff_hz": "Kirchhoff Hz"}
    header = "| mode | × | " + "".join(f"{extra_names[k]} | " for k in extra) + "analytic Hz | " + " | ".join(
        f"FEM Hz @ {r['resolution']:g} | error % | split %" for r in runs) + f" | error % extrapolated (edge{'⁴' if order == 2 else '²'} fit) |"
    lines += [header, "|---|---:|" + "---:|" * (len(extra) + 2 + 3 * len(runs))]
    mixed = False
    for i, ref in enumerate(case["references"]):
        cells = [ref["label"], str(ref["multiplicity"])] + [_fmt(ref[k], ".2f") for k in extra] + [f"{ref['hz']:.2f}"]
        for r in runs:
            m = r["modes"][i]
            flag = "*" if m.get("min_membership", 1.0) < 0.5 else ""
            mixed |= bool(flag)
            cells += [f"{m['fem_hz']:.2f}", f"{m['error_pct']:+.2f}{flag}", f"{m['split_pct']:.2f}"]
        cells.append(_fmt(case["extrapolated_error_pct"][i], "+.2f"))
        lines.append("| " + " | ".join(cells) + " |")
    if mixed:
        lines += ["", "\\* a member of this multiplet does not look like its kind (the mesh is too coarse to separate "
                  "nearby modes of different kinds); the match is by frequency."]
    return lines + [""]


def _at_default_markdown(rows: list[dict]) -> list[str]:
    first = rows[0]
    lines = [f"## (a′) Both tet orders at the default preset's resolution ({first['resolution']:g})", "",
             f"The `default` preset solves with tet order {first['default_order']}. Acceptance (issue 19): Lamb's T2, "
             "S2, S1 and the bar's first three bending pairs within 1 %, the plate's first five modes within 2 %.", "",
             "| case | mode | analytic Hz | order 1 error % | order 2 error % |", "|---|---|---:|---:|---:|"]
    for row in rows:
        for i, (label, hz) in enumerate(zip(row["labels"], row["analytic_hz"])):
            cells = [row["case"], label, f"{hz:.2f}"] + [f"{row['orders'][o]['error_pct'][i]:+.2f}" for o in ("1", "2")]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| case | DOFs order 1 | s | DOFs order 2 | s | default: worst of the checked modes | met |",
              "|---|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        one, two, acc = row["orders"]["1"], row["orders"]["2"], row["acceptance"]
        lines.append(f"| {row['case']} | {one['n_dofs']} | {one['seconds']:.1f} | {two['n_dofs']} | {two['seconds']:.1f} | "
                     f"{acc['worst_pct']:.2f} % of ≤ {acc['limit_pct']:g} % (first {acc['modes']}) | "
                     f"{'yes' if acc['met'] else 'no'} |")
    return lines + [""]


def _ratio_cells(partials: list[dict], n: int) -> list[str]:
    ratios = [p["ratio"] for p in partials[1:n]]
    return [f"{r:.3f}" for r in ratios] + ["–"] * (n - 1 - len(ratios))


def _recordings_markdown(part: dict, peaks: PeakPicking) -> list[str]:
    n = peaks.n_partials
    lines = []
    for inst in part["instruments"]:
        model, bar, summary = inst["model"], inst["bar"], inst["summary"]
        lines += [f"### {inst['group']} (FluidR3) against a plain {bar['material']} bar "
                  f"{1000 * bar['length_m']:g} x {1000 * bar['width_m']:g} x {1000 * bar['thickness_m']:g} mm", "",
                  "| recording | root key | f1 (Hz) | " + " | ".join(f"f{k}/f1" for k in range(2, n + 1)) + " |",
                  "|---|---:|---:|" + "---:|" * (n - 1)]
        for m in inst["measured"]:
            lines.append(f"| {m['sample_name']} | {m['root_key']} | {m['partials'][0]['hz']:.1f} | "
                         + " | ".join(_ratio_cells(m["partials"], n)) + " |")
        lines.append(f"| **model: synthesized strike** (scaled to {model['length_m'] * 1000:.0f} mm) | "
                     f"{model['plotted_root_key']} | {model['partials'][0]['hz']:.1f} | "
                     + " | ".join(f"{c}{' (' + p['mode'] + ')' if c != '–' else ''}" for c, p in
                                  zip(_ratio_cells(model["partials"], n), model["partials"][1:] + [{}] * n)) + " |")
        lines += ["", "| quantity | measured (median over notes) | modelled | difference % |", "|---|---:|---:|---:|"]
        for key, row in summary.items():
            if key.startswith("bending"):
                k = key[len("bending")]
                name = (f"bending {k} / bending 1 (FEM mode; measured: the partial within {100 * BENDING_MATCH:g} % "
                        f"of it, found in {row['notes']}/{len(inst['measured'])} notes)")
            else:
                name = f"{key}, partials as picked ({row['notes']}/{len(inst['measured'])} notes have it)"
            measured = _fmt(row["measured"]) if row["measured"] is not None else "none"
            lines.append(f"| {name} | {measured} | {_fmt(row['model'])} | {_fmt(row['difference_pct'], '+.1f')} |")
        theory = model["theory_ratios"]
        lines.append(f"| bending 2, 3 / bending 1: Timoshenko (Euler–Bernoulli) for this bar | | "
                     f"{theory['timoshenko'][1]:.3f}, {theory['timoshenko'][2]:.3f} "
                     f"({theory['euler_bernoulli'][1]:.3f}, {theory['euler_bernoulli'][2]:.3f}) | |")
        lines += ["", "Modes of the modelled bar up to the last picked partial (ratio to bending 1; B bending across "
                  "the thickness, L lateral bending, T torsion, A axial): "
                  + ", ".join(f"{m['ratio']:.2f}{m['type']}" for m in model["modes"]) + ".", ""]
    return lines


def _decay_markdown(part: dict) -> list[str]:
    lines = ["## (c) Decay times against the recordings", "",
             f"T60 (60 dB decay) of the first {N_DECAY_PARTIALS} partials of each recording, by `calibrate`'s "
             "complex demodulation (synth/sound/calibration.py), against the modelled bar with the material's "
             "table damping and with the damping fitted to that recording (Rayleigh, and the model that fits it "
             "best); within 25 %: |fitted / measured − 1| ≤ 0.25.", "",
             "| instrument | recording | partial Hz | measured T60 (s) | table T60 (s) | Rayleigh fit T60 (s) | "
             "best model | its T60 (s) | best within 25 % |", "|---|---|---:|---:|---:|---:|---|---:|---|"]
    within = total = 0
    for inst in part["instruments"]:
        for row in inst.get("decay_times", []):
            if "error" in row:
                lines.append(f"| {inst['group']} | {row['sample_name'] or row['root_key']} | – | {row['error']} | | | | | |")
                continue
            for p in row["partials"]:
                ok = abs(p["best_t60_s"] / p["measured_t60_s"] - 1) <= 0.25
                within, total = within + ok, total + 1
                lines.append(f"| {inst['group']} | {row['sample_name'] or row['root_key']} | {p['hz']:.1f} | "
                             f"{p['measured_t60_s']:.3f} | {p['table_t60_s']:.3f} | {p['rayleigh_t60_s']:.3f} | "
                             f"{row['best_model']} | {p['best_t60_s']:.3f} | {'yes' if ok else 'no'} |")
    lines += ["", f"Within 25 %: {within} of {total} partials.", ""]
    return lines


def _summary(measured: list[dict], model_partials: list[dict], bending: list[float]) -> dict:
    """Measured (median over notes) against modelled ratios: f2/f1 and f3/f1 as picked, and the bending series."""
    def row(values, model_value):
        meas = float(np.median(values)) if values else None
        diff = None if meas is None or model_value is None else 100.0 * (model_value / meas - 1.0)
        return {"measured": meas, "model": model_value, "difference_pct": diff, "notes": len(values)}

    out = {}
    for k in (2, 3):
        values = [m["partials"][k - 1]["ratio"] for m in measured if len(m["partials"]) >= k]
        out[f"f{k}/f1"] = row(values, model_partials[k - 1]["ratio"] if len(model_partials) >= k else None)
    for k in (2, 3):
        if len(bending) < k:
            continue
        target = bending[k - 1]
        near = []
        for m in measured:
            candidates = [p["ratio"] for p in m["partials"][1:] if abs(p["ratio"] / target - 1) <= BENDING_MATCH]
            if candidates:
                near.append(min(candidates, key=lambda r: abs(r / target - 1)))
        out[f"bending{k}/bending1"] = row(near, target)
    return out


def _markdown(result: dict, config: ValidationConfig) -> str:
    lines = [f"# validation ({config.name})", "", config.description, "",
             f"Measured in {result['duration_s']:.0f} s on {result['machine']}, one BLAS thread.", ""]
    if result["fem"]:
        if config.fem.tet_order == 2:
            intro = ("Quadratic (10-node) tetrahedra over tetgen meshes, mid-edge nodes curved onto smooth surfaces "
                     "(synth.geometry.quadratic), no cache. A row is a multiplet (× = its size): FEM Hz is the mean of "
                     "its FEM modes, error % = FEM / analytic − 1, split % = (max − min) / analytic over its members. "
                     "The last column extrapolates the two finest meshes to zero edge length assuming error ∝ edge⁴ "
                     "(valid only once the meshes are in the asymptotic range).")
        else:
            intro = ("Linear tetrahedra (tetgen), no cache. A row is a multiplet (× = its size): FEM Hz is the mean of "
                     "its FEM modes, error % = FEM / analytic − 1, split % = (max − min) / analytic over its members. "
                     "Linear tets are too stiff (in bending above all), so the errors are positive and fall with the "
                     "edge length. The last column extrapolates the two finest meshes to zero edge length assuming "
                     "error ∝ edge² (valid only once the meshes are in the asymptotic range): what remains estimates "
                     "the reference theory's own error and, for the sphere, the faceting of its surface.")
        lines += ["## (a) FEM against analytic solutions", "", intro, "",
                  "References: bar — Timoshenko beam with Cowper's shear coefficient (Euler–Bernoulli, "
                  "cos βL cosh βL = 1, alongside), both solved here; sphere — Lamb (1882), roots of the exact "
                  "frequency equations (spherical Bessel functions); plate — Mindlin plate (κ = π²/12) by a converged "
                  "Legendre Rayleigh–Ritz solve, Kirchhoff alongside (the same solver reproduces Leissa's free "
                  "square plate, λ² = 13.468, 19.596, 24.270, 34.801 at ν = 0.3).", ""]
        for case in result["fem"]:
            lines += _fem_markdown(case)
    if result.get("at_default"):
        lines += _at_default_markdown(result["at_default"])
    if result.get("recordings"):
        lines += ["## (b) Synthesized against real recordings (FluidR3)", "",
                  "Partials: the strongest spectral peak within "
                  f"{config.recordings.peaks.f1_search_cents:g} cents of the note (root key) is f1; then the peaks above "
                  f"it within {-config.recordings.peaks.threshold_db:g} dB of the strongest, by frequency (same picking "
                  "on the synthesized clip, whose partials carry the type of the nearest mode). The model is scaled so "
                  "its first bending mode equals the first recording's f1. The bars are plain rectangular bars: real "
                  "xylophone bars are undercut (arched) to tune bending 2 to 3 f1, so a plain wooden bar is expected "
                  "to miss the xylophone's ratios; glockenspiel bars are plain and should match.", ""]
        lines += _recordings_markdown(result["recordings"], config.recordings.peaks)
        lines += _decay_markdown(result["recordings"])
    lines += [f"Command: `{result['command']}`", "", "![convergence](convergence.png)", ""]
    if result.get("recordings"):
        lines.append("![spectra](spectra.png)\n")
    return "\n".join(lines)


def _png_bytes(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def _plot_convergence(fem: list[dict]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    fig, axes = plt.subplots(1, max(1, len(fem)), figsize=(4.6 * max(1, len(fem)), 4.0), squeeze=False)
    for ax, case in zip(axes[0], fem):
        dofs = [r["n_dofs"] for r in case["runs"]]
        for i, ref in enumerate(case["references"]):
            errors = [abs(r["modes"][i]["error_pct"]) for r in case["runs"]]
            ax.loglog(dofs, np.maximum(errors, 1e-4), "o-", label=ref["label"], ms=4)
        if len(dofs) >= 2:  # guide: error ~ h ~ DOFs^(-1/3) and ~ h^2 ~ DOFs^(-2/3)
            x = np.array([min(dofs), max(dofs)], dtype=float)
            top = max(abs(r["modes"][0]["error_pct"]) for r in case["runs"][:1])
            ax.loglog(x, top * (x / x[0]) ** (-2 / 3), "k:", lw=0.8, label="∝ DOFs^-2/3 (∝ h²)")
        ax.set_xlabel("DOFs")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_ylabel("|FEM / analytic − 1| (%)")
        ax.set_title(case["title"], fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    data = _png_bytes(fig)
    plt.close(fig)
    return data


def _plot_spectra(part: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    instruments = part["instruments"]
    fig, axes = plt.subplots(len(instruments), 2, figsize=(11, 3.3 * len(instruments)), squeeze=False, sharey=True)
    for row, inst in zip(axes, instruments):
        first = inst["measured"][0]
        model = inst["model"]
        top = max(first["partials"][-1]["hz"] * 1.25, model["partials"][-1]["hz"] * 1.25, 7 * first["partials"][0]["hz"])
        for ax, (freqs, db), partials, title, color in (
                (row[0], first["spectrum"], first["partials"], f"real: FluidR3 {inst['group']}, {first['sample_name']}",
                 "C0"),
                (row[1], model["spectrum"], model["partials"],
                 f"synthesized: {inst['bar']['material']} bar ({model['length_m'] * 1000:.0f} mm, {model['n_tets']} tets)",
                 "C3")):
            keep = freqs <= top
            ax.plot(freqs[keep] / 1000, db[keep], color=color, lw=0.7)
            for p in partials:
                ax.plot(p["hz"] / 1000, p["db"], "kv", ms=5)
                label = f"{p['ratio']:.2f}" + (p.get("mode", "") if p is not partials[0] else "")
                ax.annotate(label, (p["hz"] / 1000, p["db"]), xytext=(0, 6), textcoords="offset points",
                            ha="center", fontsize=7)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("frequency (kHz)")
            ax.set_ylim(-90, 8)
            ax.grid(alpha=0.3)
        row[0].set_ylabel("magnitude (dB re max)")
    fig.suptitle("partials marked with f / f1 (model: B bending, L lateral, T torsion, A axial)", fontsize=9)
    fig.tight_layout()
    data = _png_bytes(fig)
    plt.close(fig)
    return data


def _json_ready(value):
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items() if k != "spectrum"}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def _config_dict(config: ValidationConfig) -> dict:
    data = dataclasses.asdict(config)
    instruments = data["recordings"].pop("instruments")
    data["recordings"]["instruments"] = {i.pop("group"): i for i in instruments}
    return _json_ready(data)


def run_validation(config: ValidationConfig, out_dir: str | Path | None = None, *, command: str | None = None,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Run ``config``: write results.md, results.json, convergence.png, spectra.png, config.yaml and command.txt
    into ``out_dir`` (default ``experiments/results/validation/``); return what results.json holds."""
    import platform

    import yaml
    from threadpoolctl import threadpool_limits

    from synth.cache import atomic_write_bytes
    from synth.materials import get_material

    out = Path(out_dir) if out_dir is not None else RESULTS_DIR
    out.mkdir(parents=True, exist_ok=True)
    progress = progress or (lambda message: print(f"[validation] {message}", file=sys.stderr, flush=True))
    command = command or f"audible-shapes validation --config {config.name} -o {out}"
    t0 = time.perf_counter()
    fem, recordings = [], None
    material = get_material(config.fem.material)
    with threadpool_limits(1), tempfile.TemporaryDirectory(prefix="validation-") as work:
        builders = {"bar": (_bar_case, config.fem.bar), "sphere": (_sphere_case, config.fem.sphere),
                    "plate": (_plate_case, config.fem.plate)}
        for case in config.fem.cases:
            build, case_config = builders[case]
            case_result = build(case_config, material, config.fem.backend, progress, config.fem.tet_order)
            case_result["extrapolated_error_pct"] = _extrapolate(case_result["runs"])
            fem.append(case_result)
        at_default = _at_default_resolution(config.fem, builders, material, progress)
        if config.recordings.enabled:
            recordings = _recordings_part(config.recordings, Path(work), progress)
    result = {"name": config.name, "description": config.description, "command": command,
              "machine": f"{platform.machine()}, {__import__('os').cpu_count()} CPUs", "fem": fem,
              "at_default": at_default, "recordings": recordings, "config": _config_dict(config)}
    result["duration_s"] = time.perf_counter() - t0
    markdown = _markdown(result, config)
    plots = ["convergence.png"]
    atomic_write_bytes(out / "convergence.png", _plot_convergence(fem))
    if recordings:
        atomic_write_bytes(out / "spectra.png", _plot_spectra(recordings))
        plots.append("spectra.png")
    result["plots"] = plots
    ready = _json_ready(result)
    write_run_folder(out, markdown=markdown, result=ready, command=command,
                     files={"config.yaml": yaml.safe_dump(result["config"], sort_keys=False).encode()})
    return ready


def _cmd_validation(args) -> int:
    config = load_validation_config(args.config)
    if args.order is not None:
        config = dataclasses.replace(config, fem=dataclasses.replace(config.fem, tet_order=args.order))
    command = shlex.join(["audible-shapes", "validation", "--config", str(args.config)]
                         + (["--order", str(args.order)] if args.order is not None else [])
                         + (["-o", str(args.output)] if args.output else []))
    out = Path(args.output) if args.output else RESULTS_DIR
    result = run_validation(config, out, command=command)
    print((out / "results.md").read_text())
    print(f"wrote {out}/results.md, results.json, config.yaml, command.txt and {len(result['plots'])} plots "
          f"in {result['duration_s']:.0f} s", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("validation", help="FEM against analytic solutions (bar, sphere, plate) and "
                                                 "synthesized bars against FluidR3 glockenspiel/xylophone recordings")
    p.add_argument("--config", default="small", help="small (2 CPU cores, about a minute), full (finer meshes) "
                                                     "or a YAML path")
    p.add_argument("--order", type=int, choices=(1, 2), default=None,
                   help="tet order of the FEM runs (default: the config's fem.tet_order, 1): 2 for quadratic tets")
    p.add_argument("-o", "--output", default=None, help="results folder (default experiments/results/validation)")
    p.set_defaults(func=_cmd_validation)
