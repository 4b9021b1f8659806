"""Materials: elastic constants, density, contact and damping parameters.

Damping (``damping_model``, per material in ``configs/materials.yaml``); a mode of angular frequency ``w`` (rad/s)
has damping ratio ``zeta`` and decays as ``exp(-zeta*w*t)``:

- ``rayleigh`` (the default; the original SoundSynth pipeline's): the damping matrix is ``C = alpha * K + beta * M``
  with ``alpha = damping_stiffness_s`` and ``beta = damping_mass_per_s``, so ``zeta = (alpha*w + beta/w)/2``;
- ``loss_factor``: one loss factor ``eta = loss_factor`` for every mode, ``zeta = eta / 2``;
- ``power_law``: a fitted curve ``zeta(f) = damping_zeta_at_1khz * (f / 1 kHz) ** damping_exponent``.

The three are the models that ``audible-shapes calibrate`` fits to recordings (:mod:`synth.sound.calibration`).
"""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from .config import CONFIG_DIR, check_range, from_mapping, load_yaml
from .errors import ConfigError

__all__ = [
    "Material",
    "load_materials",
    "get_material",
    "material_names",
    "damping_ratio",
    "decay_time_s",
    "damping_models_used",
    "DAMPING_MODELS",
    "SOUND20K_MATERIALS",
]

#: Damping models a material may use (``damping_model``); the same names as :mod:`synth.sound.calibration`'s fits.
DAMPING_MODELS = ("rayleigh", "loss_factor", "power_law")

SOUND20K_MATERIALS = ("ceramic", "polystyrene", "steel", "mdf", "wood", "polycarbonate", "aluminum")


@dataclasses.dataclass(frozen=True)
class Material:
    """An isotropic, linearly elastic material with a damping model (Rayleigh by default).

    Parameters
    ----------
    name : str
    youngs_modulus_pa : float > 0
        Young's modulus E in Pa.
    poisson_ratio : float in (-1, 0.5)
        Poisson's ratio nu (0.5 would be incompressible and makes lambda infinite).
    density_kg_m3 : float > 0
    friction : float >= 0
        Coulomb friction coefficient for the rigid-body engine.
    restitution : float in [0, 1]
        Coefficient of restitution for the rigid-body engine.
    damping_stiffness_s : float >= 0
        Rayleigh alpha (multiplies K), in s.
    damping_mass_per_s : float >= 0
        Rayleigh beta (multiplies M), in 1/s.
    damping_model : {"rayleigh", "loss_factor", "power_law"}
        Which damping the modal model applies (see the module docstring); the parameters of the other models
        are kept (for comparison) but unused.  ``loss_factor`` needs ``loss_factor`` > 0, ``power_law`` needs
        ``damping_zeta_at_1khz`` > 0.
    loss_factor : float in [0, 2)
        eta of the ``loss_factor`` model (zeta = eta / 2 for every mode).
    damping_zeta_at_1khz : float in [0, 1)
        zeta at 1 kHz of the ``power_law`` model.
    damping_exponent : float in [-3, 3]
        Exponent b of the ``power_law`` model, ``zeta(f) = zeta_1k * (f / 1 kHz) ** b``.
    damping_note : str
        Why this material uses its damping model (the measurement behind the choice).
    """

    name: str
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_m3: float
    friction: float = 0.5
    restitution: float = 0.5
    damping_stiffness_s: float = 0.0
    damping_mass_per_s: float = 0.0
    sound20k: bool = False
    source: str = ""
    damping_model: str = "rayleigh"
    loss_factor: float = 0.0
    damping_zeta_at_1khz: float = 0.0
    damping_exponent: float = 0.0
    damping_note: str = ""

    def __post_init__(self) -> None:
        owner = f"Material '{self.name}'"
        checks = {
            "youngs_modulus_pa": dict(low=0.0, low_inclusive=False),
            "poisson_ratio": dict(low=-1.0, high=0.5, low_inclusive=False, high_inclusive=False),
            "density_kg_m3": dict(low=0.0, low_inclusive=False),
            "friction": dict(low=0.0),
            "restitution": dict(low=0.0, high=1.0),
            "damping_stiffness_s": dict(low=0.0),
            "damping_mass_per_s": dict(low=0.0),
            "loss_factor": dict(low=0.0, high=2.0, high_inclusive=False),
            "damping_zeta_at_1khz": dict(low=0.0, high=1.0, high_inclusive=False),
            "damping_exponent": dict(low=-3.0, high=3.0),
        }
        for field_name, limits in checks.items():
            value = check_range(owner, field_name, getattr(self, field_name), **limits)
            object.__setattr__(self, field_name, value)
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"'name' of Material must be a non-empty string; got {self.name!r}")
        if self.damping_model not in DAMPING_MODELS:
            raise ConfigError(f"'damping_model' of {owner} must be one of {', '.join(DAMPING_MODELS)}; "
                              f"got {self.damping_model!r}")
        needs = {"loss_factor": "loss_factor", "power_law": "damping_zeta_at_1khz"}.get(self.damping_model)
        if needs and getattr(self, needs) <= 0:
            raise ConfigError(f"{owner} uses damping_model '{self.damping_model}', which needs '{needs}' > 0; "
                              f"got {getattr(self, needs)!r}")

    @property
    def wave_speed_m_s(self) -> float:
        """sqrt(E / rho), the speed that sets every modal frequency of a given shape."""
        return math.sqrt(self.youngs_modulus_pa / self.density_kg_m3)

    def with_values(self, **changes: float) -> "Material":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)


def damping_ratio(material: Material, angular_frequency_rad_s: np.ndarray | float) -> np.ndarray:
    """The damping ratio zeta of modes at angular frequencies ``w`` > 0 (rad/s) under the material's model.

    ``rayleigh``: ``(alpha*w + beta/w) / 2``; ``loss_factor``: ``eta / 2``; ``power_law``:
    ``zeta_1k * (w / (2 pi 1000)) ** b`` (see the module docstring).
    """
    omega = np.asarray(angular_frequency_rad_s, dtype=np.float64)
    if material.damping_model == "loss_factor":
        return np.full_like(omega, 0.5 * material.loss_factor)
    if material.damping_model == "power_law":
        return material.damping_zeta_at_1khz * (omega / (2.0 * np.pi * 1000.0)) ** material.damping_exponent
    return 0.5 * (material.damping_stiffness_s * omega + material.damping_mass_per_s / omega)


def damping_models_used(*materials: Material | str) -> dict[str, str]:
    """``{material name: damping model}`` for the materials given (names or Materials), as clips' ``fidelity``
    records it (``"damping_models"``)."""
    return {m.name: m.damping_model for m in (get_material(x) for x in materials)}


def decay_time_s(material: Material, frequency_hz: np.ndarray | float, *, drop_db: float = 60.0) -> np.ndarray:
    """Time (s) for a free mode at ``frequency_hz`` to decay by ``drop_db`` (T60 by default)."""
    omega = 2.0 * np.pi * np.asarray(frequency_hz, dtype=np.float64)
    rate = damping_ratio(material, omega) * omega
    with np.errstate(divide="ignore"):
        return (drop_db / 20.0) * np.log(10.0) / rate


@lru_cache(maxsize=8)
def _load(path: str) -> dict[str, Material]:
    data = load_yaml(path)
    if not isinstance(data, dict) or set(data) != {"materials"}:
        keys = sorted(data) if isinstance(data, dict) else data
        raise ConfigError(f"{path}: expected a single top-level key 'materials'; got {keys!r}")
    table = {}
    for name, entry in (data["materials"] or {}).items():
        table[str(name)] = from_mapping(Material, entry, path=f"materials.{name}", extra={"name": str(name)})
    return table


def load_materials(path: str | Path | None = None) -> dict[str, Material]:
    """All materials in ``path`` (default ``configs/materials.yaml``), by name."""
    return dict(_load(str(Path(path) if path else CONFIG_DIR / "materials.yaml")))


def material_names(path: str | Path | None = None) -> list[str]:
    return list(load_materials(path))


def get_material(name: str | Material, path: str | Path | None = None) -> Material:
    """Look a material up by name (case-insensitive); a Material passes through."""
    if isinstance(name, Material):
        return name
    table = load_materials(path)
    key = str(name).lower()
    if key not in table:
        raise ConfigError(f"unknown material {name!r}; known materials: {', '.join(table)}")
    return table[key]
