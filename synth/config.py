"""Strict construction of frozen config dataclasses from YAML mappings.

Unknown keys fail with their dotted path (``materials.steel.youngs_modulus``), as
pyrallis' ``decode_dataclass`` does; range checks live in each dataclass'
``__post_init__`` and raise :class:`~synth.errors.ConfigError`.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping, TypeVar

import numpy as np
import yaml

from .errors import ConfigError

__all__ = ["CONFIG_DIR", "from_mapping", "load_yaml", "bundled_config_path", "check_range", "check_finite",
           "check_int", "check_positive", "check_vector3", "check_resolution", "reduce_frozen_dataclass"]

#: The repository's ``configs/`` folder (the package is installed editable).
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

T = TypeVar("T")


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file, raising :class:`ConfigError` with the path on failure."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with path.open("r", encoding="utf-8") as handle:
            return yaml.safe_load(handle)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc


def bundled_config_path(name_or_path: str | Path, folder: Path, what: str) -> Path:
    """``name_or_path`` if it is a file, else ``folder / NAME.yaml``; ConfigError listing the bundled names."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    bundled = folder / f"{name_or_path}.yaml"
    if not bundled.is_file():
        names = sorted(p.stem for p in folder.glob("*.yaml"))
        raise ConfigError(f"{what} {name_or_path!r} is neither a file nor bundled ({', '.join(names)})")
    return bundled


def from_mapping(cls: type[T], data: Mapping[str, Any], *, path: str, extra: Mapping[str, Any] | None = None) -> T:
    """Build dataclass ``cls`` from ``data``; unknown or missing keys name ``path.key``."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"'{path}' must be a mapping; got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    values = dict(extra or {})
    for key, value in data.items():
        if key not in fields:
            allowed = ", ".join(sorted(k for k in fields if k not in values))
            raise ConfigError(f"unknown key '{path}.{key}'; allowed keys: {allowed}")
        values[key] = value
    missing = [
        name
        for name, f in fields.items()
        if name not in values
        and f.default is dataclasses.MISSING
        and f.default_factory is dataclasses.MISSING  # type: ignore[misc]
    ]
    if missing:
        raise ConfigError(f"'{path}' is missing required key(s): " + ", ".join(f"'{path}.{m}'" for m in missing))
    return cls(**values)


def check_finite(owner: str, name: str, value: Any) -> float:
    """Return ``value`` as float, or raise naming ``owner.name`` if it is not a finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"'{name}' of {owner} must be a number; got {value!r}") from None
    if isinstance(value, bool) or not math.isfinite(number):
        raise ConfigError(f"'{name}' of {owner} must be a finite number; got {value!r}")
    return number


def check_int(owner: str, name: str, value: Any, *, low: int = 1) -> int:
    """Return ``value`` as int, or raise "'name' of Owner must be an integer >= low; got v" (bools are no integers)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(f"'{name}' of {owner} must be an integer >= {low}; got {value!r}")
    return int(value)


def check_range(
    owner: str,
    name: str,
    value: Any,
    *,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> float:
    """Check ``low <= value <= high`` (or strict), raising "'name' of Owner must be ...; got v"."""
    number = check_finite(owner, name, value)
    ok = True
    if low is not None:
        ok &= number >= low if low_inclusive else number > low
    if high is not None:
        ok &= number <= high if high_inclusive else number < high
    if not ok:
        if low is not None and high is not None:
            lo = "[" if low_inclusive else "("
            hi = "]" if high_inclusive else ")"
            allowed = f"in {lo}{low:g}, {high:g}{hi}"
        elif low is not None:
            allowed = f"{'>=' if low_inclusive else '>'} {low:g}"
        else:
            allowed = f"{'<=' if high_inclusive else '<'} {high:g}"
        raise ConfigError(f"'{name}' of {owner} must be {allowed}; got {value!r}")
    return number


def check_vector3(name: str, value: Any, *, error: type[Exception] = ConfigError) -> np.ndarray:
    """``value`` as a finite float 3-vector, or ``error`` naming ``name``."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{name!r} must be a 3-vector of floats; got {value!r}") from exc
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise error(f"{name!r} must be a finite 3-vector (metres); got {value!r}")
    return v


def check_positive(name: str, value: Any, *, upper: float | None = None, error: type[Exception] = ConfigError) -> float:
    """``value`` as a float in ``(0, upper)`` (``> 0`` without ``upper``), or ``error`` naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise error(f"{name!r} must be a number; got {value!r}") from exc
    if not math.isfinite(x) or x <= 0 or (upper is not None and x >= upper):
        limit = f"in (0, {upper:g})" if upper is not None else "> 0"
        raise error(f"{name!r} must be {limit}; got {value!r}")
    return x


def check_resolution(value: Any, *, error: type[Exception] = ConfigError) -> tuple[int, int]:
    """``value`` as ``(height_px, width_px)``, two integers in [1, 8192], or ``error``."""
    try:
        height, width = (int(v) for v in value)
        ok = all(float(v) == int(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise error(f"'resolution' must be (height_px, width_px); got {value!r}") from exc
    if not ok or height < 1 or width < 1 or height > 8192 or width > 8192:
        raise error(f"'resolution' must be two integers in [1, 8192] (height_px, width_px); got {value!r}")
    return height, width


def reduce_frozen_dataclass(obj):
    """``__reduce__`` of a frozen dataclass whose mappings are read-only views (``mappingproxy`` does not pickle,
    and a clip's plan crosses from a DataLoader worker to the trainer): rebuilt through its constructor from
    plain dicts, with the private attributes it cached (measurements already made)."""
    import dataclasses
    from types import MappingProxyType

    values = tuple(dict(v) if isinstance(v, MappingProxyType) else v
                   for v in (getattr(obj, f.name) for f in dataclasses.fields(obj)))
    state = {k: v for k, v in obj.__dict__.items() if k.startswith("_")}
    return (type(obj), values, state or None)
