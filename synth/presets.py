"""Fidelity presets: named sets of the knobs that trade generation speed for accuracy.

``configs/presets/{fast,default,accurate}.yaml`` each set every knob:

================== ============================================ =====================
knob               what it controls                             stage it costs
================== ============================================ =====================
tet_backend        tetgen or pytetwild                          tets, eigensolve
tet_resolution     tet edge length / bounding-box diagonal      tets, eigensolve
tet_order          1: linear (4-node), 2: quadratic (10-node)   eigensolve
                   tets
mode_budget        most modes kept per object (a safety cap:    eigensolve, synthesis
                   a ModeBudgetWarning says when it cut)
max_freq_hz        band cap (None: min(20 kHz, Nyquist))        eigensolve, synthesis
band_rule          contacts: per object, modes up to where its  eigensolve, synthesis
                   shortest contact excites 60 dB below its
                   peak (capped); fixed: up to the cap
transfer           acoustic transfer tier: none, compact, bem,  transfer
                   cached
time_step_s        physics step                                 physics
hull_max_vertices  vertices per convex collision part (0: all)  physics
sample_rate_hz     audio sample rate                            synthesis
video_resolution   rendered frame size (height, width)          rendering
video_fps          rendered frame rate                          rendering
================== ============================================ =====================

``default`` is what the bundled scenes and datasets use; ``accurate`` is the reference that
``audible-shapes bench`` measures the other settings against.  A preset applies to a scene
with :meth:`FidelityPreset.apply`; a dataset config names one with ``preset:`` and may
override single knobs.  Every clip's ``labels.json`` records the preset and the knob values
(``fidelity``).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

from .config import CONFIG_DIR, bundled_config_path, check_range, from_mapping, load_yaml
from .errors import ConfigError

__all__ = ["FidelityPreset", "load_preset", "check_hull_max_vertices", "check_tet_order", "check_band_rule", "BAND_RULES", "TET_ORDERS", "PRESET_NAMES", "PRESET_DIR", "SCENE_KNOBS", "VIDEO_KNOBS", "KNOBS"]

PRESET_DIR = CONFIG_DIR / "presets"
PRESET_NAMES = ("fast", "default", "accurate")
#: Knobs that a :class:`~synth.physics.scenes.SceneConfig` carries, and those only rendering uses.
SCENE_KNOBS = ("tet_backend", "tet_resolution", "tet_order", "mode_budget", "max_freq_hz", "band_rule", "transfer", "time_step_s",
               "hull_max_vertices", "sample_rate_hz")
VIDEO_KNOBS = ("video_resolution", "video_fps")
KNOBS = SCENE_KNOBS + VIDEO_KNOBS
TET_BACKENDS = ("tetgen", "pytetwild")
TRANSFER_TIERS = ("none", "compact", "bem", "cached")
TET_ORDERS = (1, 2)
#: How the upper band edge of each object's modes is chosen (synth.sound.audio.needed_band_hz).
BAND_RULES = ("contacts", "fixed")
#: The 'contacts' rule keeps modes up to where the shortest contact's spectrum is this far below its peak.
BAND_DROP_DB = 60.0


def check_band_rule(owner: str, value: Any) -> str:
    """``band_rule`` must be 'contacts' or 'fixed'."""
    if value not in BAND_RULES:
        raise ConfigError(f"'band_rule' of {owner} must be one of {BAND_RULES}; got {value!r}")
    return value


def check_tet_order(owner: str, value: Any) -> int:
    """``tet_order`` must be 1 (linear tets) or 2 (quadratic, 10-node tets)."""
    if isinstance(value, bool) or not isinstance(value, int) or value not in TET_ORDERS:
        raise ConfigError(f"'tet_order' of {owner} must be 1 (linear tets) or 2 (quadratic tets); got {value!r}")
    return value


def check_hull_max_vertices(owner: str, value: Any) -> int:
    """``hull_max_vertices`` must be 0 (keep every hull vertex) or an integer >= 8."""
    if isinstance(value, bool) or not isinstance(value, int) or not (value == 0 or value >= 8):
        raise ConfigError(f"'hull_max_vertices' of {owner} must be 0 (the full hull) or an integer >= 8; got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class FidelityPreset:
    """One value for every fidelity knob (see the module docstring)."""

    name: str
    tet_backend: str = "tetgen"
    tet_resolution: float = 0.05
    tet_order: int = 2
    mode_budget: int = 2000
    max_freq_hz: float | None = None
    band_rule: str = "contacts"
    transfer: str = "none"
    time_step_s: float = 1.0 / 300.0
    hull_max_vertices: int = 64
    sample_rate_hz: int = 44_100
    video_resolution: tuple[int, int] = (224, 224)
    video_fps: float = 30.0
    description: str = ""

    def __post_init__(self) -> None:
        owner = f"FidelityPreset '{self.name}'"
        if self.tet_backend not in TET_BACKENDS:
            raise ConfigError(f"'tet_backend' of {owner} must be one of {TET_BACKENDS}; got {self.tet_backend!r}")
        object.__setattr__(self, "tet_resolution", check_range(owner, "tet_resolution", self.tet_resolution,
                                                               low=0.0, high=1.0, low_inclusive=False))
        check_tet_order(owner, self.tet_order)
        check_band_rule(owner, self.band_rule)
        if not (isinstance(self.mode_budget, int) and not isinstance(self.mode_budget, bool) and self.mode_budget >= 1):
            raise ConfigError(f"'mode_budget' of {owner} must be an integer >= 1; got {self.mode_budget!r}")
        if not (isinstance(self.sample_rate_hz, int) and 8000 <= self.sample_rate_hz <= 192_000):
            raise ConfigError(f"'sample_rate_hz' of {owner} must be an integer in [8000, 192000]; got {self.sample_rate_hz!r}")
        if self.max_freq_hz is not None:
            value = check_range(owner, "max_freq_hz", self.max_freq_hz, low=20.0, low_inclusive=False)
            if value > self.sample_rate_hz / 2:
                raise ConfigError(f"'max_freq_hz' of {owner} ({value:g} Hz) exceeds the Nyquist frequency "
                                  f"{self.sample_rate_hz / 2:g} Hz of its sample_rate_hz")
            object.__setattr__(self, "max_freq_hz", value)
        if self.transfer not in TRANSFER_TIERS:
            raise ConfigError(f"'transfer' of {owner} must be one of {TRANSFER_TIERS}; got {self.transfer!r}")
        object.__setattr__(self, "time_step_s", check_range(owner, "time_step_s", self.time_step_s, low=1e-5, high=0.05))
        check_hull_max_vertices(owner, self.hull_max_vertices)
        try:
            resolution = tuple(int(v) for v in self.video_resolution)
        except (TypeError, ValueError):
            resolution = ()
        if len(resolution) != 2 or min(resolution) < 16 or any(v % 2 for v in resolution):
            raise ConfigError(f"'video_resolution' of {owner} must be two even integers >= 16; got {self.video_resolution!r}")
        object.__setattr__(self, "video_resolution", resolution)
        object.__setattr__(self, "video_fps", check_range(owner, "video_fps", self.video_fps, low=1.0, high=240.0))

    def knobs(self) -> dict[str, Any]:
        """Every knob's value (JSON-ready: lists, not tuples)."""
        values = {k: getattr(self, k) for k in KNOBS}
        values["video_resolution"] = list(self.video_resolution)
        return values

    def replace(self, **knobs: Any) -> "FidelityPreset":
        """This preset with some knobs changed (validated); unknown knob names raise ConfigError."""
        unknown = sorted(set(knobs) - set(KNOBS) - {"name", "description"})
        if unknown:
            raise ConfigError(f"unknown fidelity knob(s) {unknown}; known: {', '.join(KNOBS)}")
        return dataclasses.replace(self, **knobs)

    def apply(self, scene):
        """``scene`` (a :class:`~synth.physics.scenes.SceneConfig`) with this preset's scene knobs and name."""
        return dataclasses.replace(scene, preset=self.name, **{k: getattr(self, k) for k in SCENE_KNOBS})


@functools.lru_cache(maxsize=64)
def _load(path: Path, mtime_ns: int) -> FidelityPreset:
    data = load_yaml(path) or {}
    extra = {} if isinstance(data, dict) and "name" in data else {"name": path.stem}
    return from_mapping(FidelityPreset, data, path=str(path.name), extra=extra)


def load_preset(name_or_path: str | Path | FidelityPreset) -> FidelityPreset:
    """A preset by bundled name (``fast``, ``default``, ``accurate``) or YAML path."""
    if isinstance(name_or_path, FidelityPreset):
        return name_or_path
    path = bundled_config_path(name_or_path, PRESET_DIR, "fidelity preset").resolve()
    return _load(path, path.stat().st_mtime_ns)

