"""Scene configurations (``configs/scenarios/*.yaml``) and their objects.

A scenario names one of the nine frameworks of :mod:`synth.physics.simulation`, the clip's
length and physics step, a camera (the listener sits at the camera unless given),
and its objects: listed explicitly, sampled, or both::

    name: ramp_two_rollers
    framework: ramp
    framework_options: {angle_deg: 25}
    duration_s: 3.0
    camera: {position_m: [1.5, -3.0, 1.5], look_at_m: [0.2, 0.0, 0.3], fov_deg: 45}
    objects:
      - {shape: ball_small, material: steel, support: ramp_top, drop_height_m: 0.05}
    sample: {count: 1, support: ramp_top, drop_height_m: [0.05, 0.3]}

Sampled objects follow the paper's two constraints: every sampled object of one
scene shares one size class (similar real sizes), and that class must be
realistic on the support (large objects only on the ground).  Unknown keys and
out-of-range values raise :class:`~synth.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import zlib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config import CONFIG_DIR, check_range, from_mapping, load_yaml
from ..errors import ConfigError
from .simulation import DEFAULT_TIME_STEP_S, FRAMEWORKS, Framework, build_framework
from .strike import StrikeConfig, strike_from_value

__all__ = [
    "CameraConfig",
    "ObjectConfig",
    "SampleConfig",
    "SceneConfig",
    "ResolvedObject",
    "load_scene",
    "scenario_names",
    "scenario_path",
    "resolve_objects",
    "TRANSFER_TIERS",
    "SCENARIO_DIR",
]

SCENARIO_DIR = CONFIG_DIR / "scenarios"
TRANSFER_TIERS = ("none", "compact", "bem", "cached")


def _vec3(owner: str, name: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"'{name}' of {owner} must be a list of three numbers; got {value!r}")
    return tuple(check_range(owner, f"{name}[{i}]", v) for i, v in enumerate(value))  # type: ignore[return-value]


def _range(owner: str, name: str, value: Any, *, low: float = 0.0) -> tuple[float, float]:
    if isinstance(value, (int, float)):
        value = [value, value]
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f"'{name}' of {owner} must be a number or [low, high]; got {value!r}")
    lo, hi = (check_range(owner, name, v, low=low) for v in value)
    if lo > hi:
        raise ConfigError(f"'{name}' of {owner} must have low <= high; got {list(value)!r}")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    position_m: tuple[float, float, float]
    look_at_m: tuple[float, float, float]
    fov_deg: float = 45.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _vec3("CameraConfig", "position_m", self.position_m))
        object.__setattr__(self, "look_at_m", _vec3("CameraConfig", "look_at_m", self.look_at_m))
        object.__setattr__(self, "fov_deg", check_range("CameraConfig", "fov_deg", self.fov_deg, low=1.0, high=170.0))


@dataclasses.dataclass(frozen=True)
class ObjectConfig:
    """One object: a shape (library name, ``category[:seed]`` or a mesh path), material, size and state.

    Give either ``position_m`` (centre of mass, world frame) or ``support`` (a named
    support of the framework: the object is placed at ``xy_m`` or a random point of it,
    its lowest point ``drop_height_m`` above the support).
    """

    shape: str
    material: str | None = None
    size_m: float | None = None
    position_m: tuple[float, float, float] | None = None
    support: str | None = None
    xy_m: tuple[float, float] | None = None
    drop_height_m: float = 0.0
    orientation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    linear_velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    collision: str = "auto"

    def __post_init__(self) -> None:
        owner = f"ObjectConfig '{self.shape}'"
        if not isinstance(self.shape, str) or not self.shape:
            raise ConfigError(f"'shape' of ObjectConfig must be a non-empty string; got {self.shape!r}")
        if self.size_m is not None:
            object.__setattr__(self, "size_m", check_range(owner, "size_m", self.size_m, low=0.0, low_inclusive=False))
        if (self.position_m is None) == (self.support is None):
            raise ConfigError(f"{owner} needs exactly one of 'position_m' or 'support'")
        if self.position_m is not None:
            object.__setattr__(self, "position_m", _vec3(owner, "position_m", self.position_m))
        if self.xy_m is not None:
            if not isinstance(self.xy_m, (list, tuple)) or len(self.xy_m) != 2:
                raise ConfigError(f"'xy_m' of {owner} must be [x, y]; got {self.xy_m!r}")
            object.__setattr__(self, "xy_m", tuple(check_range(owner, "xy_m", v) for v in self.xy_m))
        object.__setattr__(self, "drop_height_m", check_range(owner, "drop_height_m", self.drop_height_m, low=0.0))
        for name in ("orientation_deg", "linear_velocity_m_s", "angular_velocity_rad_s"):
            object.__setattr__(self, name, _vec3(owner, name, getattr(self, name)))
        if self.collision not in ("auto", "hull", "vhacd"):
            raise ConfigError(f"'collision' of {owner} must be 'auto', 'hull' or 'vhacd'; got {self.collision!r}")


#: How sampled objects are drawn (``SampleConfig.balance``; dataset configs pass theirs on).
BALANCES = ("shapes", "materials")


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    """Objects drawn from the default shape set (see the module docstring for the constraints)."""

    count: int
    support: str
    drop_height_m: tuple[float, float] = (0.05, 0.5)
    speed_m_s: tuple[float, float] = (0.0, 0.0)
    spin_rad_s: tuple[float, float] = (0.0, 0.0)
    size_classes: tuple[str, ...] | None = None
    categories: tuple[str, ...] | None = None
    materials: tuple[str, ...] | None = None
    #: ``'shapes'``: draw a shape, then one of its materials (every shape equally likely to lead a scene);
    #: ``'materials'``: draw a material uniformly, then a shape that has it (every material equally likely).
    balance: str = "shapes"

    def __post_init__(self) -> None:
        owner = "SampleConfig"
        check_balance(owner, self.balance)
        if not (isinstance(self.count, int) and 1 <= self.count <= 20):
            raise ConfigError(f"'count' of {owner} must be an integer in [1, 20]; got {self.count!r}")
        object.__setattr__(self, "drop_height_m", _range(owner, "drop_height_m", self.drop_height_m))
        object.__setattr__(self, "speed_m_s", _range(owner, "speed_m_s", self.speed_m_s))
        object.__setattr__(self, "spin_rad_s", _range(owner, "spin_rad_s", self.spin_rad_s))
        for name in ("size_classes", "categories", "materials"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                    raise ConfigError(f"'{name}' of {owner} must be a list of names; got {value!r}")
                object.__setattr__(self, name, tuple(value))


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """A scenario: framework, clip settings, camera/listener and objects."""

    name: str
    framework: str
    framework_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    duration_s: float = 3.0
    time_step_s: float = DEFAULT_TIME_STEP_S
    sample_rate_hz: int = 44_100
    transfer: str = "none"  # 'compact' is tens of dB too quiet for bending modes: see synth.sound.radiation
    static_material: str = "wood"
    camera: CameraConfig | None = None
    listener_position_m: tuple[float, float, float] | None = None
    objects: tuple[ObjectConfig, ...] = ()
    sample: SampleConfig | None = None
    tet_resolution: float = 0.05
    tet_order: int = 2  # 1: linear tets, 2: quadratic (10-node) tets (synth.geometry.quadratic)
    tet_backend: str = "tetgen"
    mode_budget: int = 2000  # a safety cap: band_rule decides the modes
    max_freq_hz: float | None = None
    band_rule: str = "contacts"  # per object from its contacts, or 'fixed' (synth.presets.BAND_RULES)
    hull_max_vertices: int = 64  # vertices per convex collision part, 0 = the full hull (synth.physics.simulation)
    preset: str | None = None  # the fidelity preset the knobs came from (synth.presets), if any
    description: str = ""
    #: Variety levers (None: off, today's clips): the striker, double hits and onset transient
    #: (synth.physics.strike), and log-normal material variation within a class (synth.materials).
    strike: StrikeConfig | None = None
    material_variation: Any = None  # synth.materials.MaterialVariation

    def __post_init__(self) -> None:
        owner = f"SceneConfig '{self.name}'"
        from ..materials import material_variation_from_value

        object.__setattr__(self, "strike", strike_from_value(self.strike, path=f"{self.name}.strike"))
        object.__setattr__(self, "material_variation", material_variation_from_value(
            self.material_variation, path=f"{self.name}.material_variation"))
        if self.framework not in FRAMEWORKS:
            raise ConfigError(f"'framework' of {owner} must be one of {', '.join(FRAMEWORKS)}; got {self.framework!r}")
        if not isinstance(self.framework_options, Mapping):
            raise ConfigError(f"'framework_options' of {owner} must be a mapping; got {self.framework_options!r}")
        object.__setattr__(self, "framework_options", dict(self.framework_options))
        object.__setattr__(self, "duration_s", check_range(owner, "duration_s", self.duration_s, low=0.0, high=600.0, low_inclusive=False))
        object.__setattr__(self, "time_step_s", check_range(owner, "time_step_s", self.time_step_s, low=1e-5, high=0.05))
        if not (isinstance(self.sample_rate_hz, int) and 8000 <= self.sample_rate_hz <= 192_000):
            raise ConfigError(f"'sample_rate_hz' of {owner} must be an integer in [8000, 192000]; got {self.sample_rate_hz!r}")
        if self.transfer not in TRANSFER_TIERS:
            raise ConfigError(f"'transfer' of {owner} must be one of {TRANSFER_TIERS}; got {self.transfer!r}")
        object.__setattr__(self, "tet_resolution", check_range(owner, "tet_resolution", self.tet_resolution, low=0.0, high=1.0, low_inclusive=False))
        if not (isinstance(self.mode_budget, int) and self.mode_budget >= 1):
            raise ConfigError(f"'mode_budget' of {owner} must be an integer >= 1; got {self.mode_budget!r}")
        if self.tet_backend not in ("tetgen", "pytetwild"):
            raise ConfigError(f"'tet_backend' of {owner} must be tetgen or pytetwild; got {self.tet_backend!r}")
        if self.max_freq_hz is not None:
            object.__setattr__(self, "max_freq_hz", check_range(owner, "max_freq_hz", self.max_freq_hz, low=20.0, low_inclusive=False))
            if self.max_freq_hz > self.sample_rate_hz / 2:
                raise ConfigError(f"'max_freq_hz' of {owner} ({self.max_freq_hz:g} Hz) exceeds the Nyquist frequency "
                                  f"{self.sample_rate_hz / 2:g} Hz of its sample_rate_hz")
        from ..presets import check_band_rule, check_hull_max_vertices, check_tet_order

        check_hull_max_vertices(owner, self.hull_max_vertices)
        check_tet_order(owner, self.tet_order)
        check_band_rule(owner, self.band_rule)
        if self.listener_position_m is not None:
            object.__setattr__(self, "listener_position_m", _vec3(owner, "listener_position_m", self.listener_position_m))
        if not self.objects and self.sample is None:
            raise ConfigError(f"{owner} has no objects: give 'objects' or 'sample'")

    def fidelity(self) -> dict[str, Any]:
        """The preset name and the fidelity knobs of this scene (recorded in every clip's labels)."""
        return {"preset": self.preset, "tet_backend": self.tet_backend, "tet_resolution": self.tet_resolution,
                "tet_order": self.tet_order, "mode_budget": self.mode_budget, "max_freq_hz": self.max_freq_hz,
                "band_rule": self.band_rule, "transfer": self.transfer,
                "time_step_s": self.time_step_s, "hull_max_vertices": self.hull_max_vertices,
                "sample_rate_hz": self.sample_rate_hz}

    @property
    def n_steps(self) -> int:
        return int(math.ceil(self.duration_s / self.time_step_s))

    def build_framework(self) -> Framework:
        return build_framework(self.framework, **self.framework_options)

    def camera_or_default(self, framework: Framework | None = None) -> CameraConfig:
        if self.camera is not None:
            return self.camera
        fw = framework or self.build_framework()
        return CameraConfig(fw.camera_position_m, fw.camera_look_at_m, fw.camera_fov_deg)

    def listener(self, framework: Framework | None = None) -> tuple[float, float, float]:
        return self.listener_position_m or self.camera_or_default(framework).position_m


def scenario_names() -> list[str]:
    """Names of the bundled scenarios (``configs/scenarios/*.yaml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def scenario_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.is_file():
        return path
    bundled = SCENARIO_DIR / f"{name_or_path}.yaml"
    if bundled.is_file():
        return bundled
    raise ConfigError(f"scene {name_or_path!r} is neither a file nor a bundled scenario ({', '.join(scenario_names())})")


def scene_from_mapping(data: Mapping[str, Any], *, path: str = "scene", name: str | None = None) -> SceneConfig:
    """Build a SceneConfig from a mapping (YAML), failing on unknown keys with their dotted path."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"'{path}' must be a mapping; got {type(data).__name__}")
    data = dict(data)
    extra: dict[str, Any] = {}
    if "name" not in data:
        extra["name"] = name or "scene"
    if "camera" in data and data["camera"] is not None:
        data["camera"] = from_mapping(CameraConfig, data["camera"], path=f"{path}.camera")
    if "objects" in data:
        objects = data["objects"] or []
        if not isinstance(objects, list):
            raise ConfigError(f"'{path}.objects' must be a list; got {type(objects).__name__}")
        data["objects"] = tuple(from_mapping(ObjectConfig, o, path=f"{path}.objects[{i}]") for i, o in enumerate(objects))
    if data.get("sample") is not None:
        data["sample"] = from_mapping(SampleConfig, data["sample"], path=f"{path}.sample")
    if data.get("preset") is not None:  # the preset's knobs, then the scene's own values over them
        from ..presets import SCENE_KNOBS, load_preset

        preset = load_preset(data["preset"])
        extra.update({k: getattr(preset, k) for k in SCENE_KNOBS})
        data["preset"] = preset.name
    return from_mapping(SceneConfig, data, path=path, extra=extra)


def load_scene(name_or_path: str | Path, *, preset: str | None = None) -> SceneConfig:
    """Load a scenario YAML by path or bundled name; ``preset`` (a fidelity preset name or path) replaces its knobs."""
    path = scenario_path(name_or_path).resolve()
    scene = _load_scene(path, path.stat().st_mtime_ns)
    if preset is not None:
        from ..presets import load_preset

        scene = load_preset(preset).apply(scene)
    return scene


@functools.lru_cache(maxsize=256)
def _load_scene(path: Path, mtime_ns: int) -> SceneConfig:
    # parsing YAML is a noticeable share of a short clip's time: a dataset loads its scenes once per process
    return scene_from_mapping(load_yaml(path), path=path.stem, name=path.stem)


@dataclasses.dataclass(frozen=True, eq=False)
class ResolvedObject:
    """An object with its shape, material and initial state decided (world frame, SI)."""

    name: str
    shape: Any  # synth.geometry.shapes.Shape
    material: Any  # synth.materials.Material
    size_m: float
    position_m: tuple[float, float, float] | None
    support: str | None
    xy_m: tuple[float, float] | None
    drop_height_m: float
    rotation: np.ndarray  # (3, 3)
    linear_velocity_m_s: tuple[float, float, float]
    angular_velocity_rad_s: tuple[float, float, float]
    collision: str
    sampled: bool


def _euler_xyz_deg(angles) -> np.ndarray:
    """Rotation matrix of extrinsic x, then y, then z rotations by ``angles`` (degrees): ``Rz @ Ry @ Rx``.

    Written out rather than ``Rotation.from_euler("xyz", angles, degrees=True).as_matrix()``: scipy goes through a
    quaternion and differs in the last bit (up to 6e-16), and the initial orientation goes to pybullet, whose
    contacts amplify that into different audio (a mug at (12, -20, 5) degrees: 2e-16 in the matrix, other bytes).
    """
    ax, ay, az = (math.radians(a) for a in angles)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (a normalized quaternion of four normal draws from ``rng``).

    Written out rather than ``Rotation.random(rng=rng).as_matrix()`` (same draws): scipy's matrix formula
    (``x^2 - y^2 - z^2 + w^2`` on the diagonal) differs in the last bit (up to 6e-16), and the initial
    orientation goes to pybullet, whose contacts amplify that into different audio.
    """
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def scene_rng(scene: SceneConfig, seed: int) -> np.random.Generator:
    """The scene's random generator: a pure function of (scene name, seed)."""
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ConfigError(f"seed must be a non-negative integer; got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(scene.name.encode())]))


@functools.lru_cache(maxsize=256)
def _shape(name: str, size_m: float | None):
    """Shapes are immutable: build each once per process (their attributes are computed once too)."""
    from ..geometry.shapes import get_shape

    return get_shape(name, size_m=size_m)


def check_balance(owner: str, balance: str) -> None:
    if balance not in BALANCES:
        raise ConfigError(f"'balance' of {owner} must be 'shapes' or 'materials'; got {balance!r}")


def _pool_materials(pool, allowed) -> list[str]:
    """The materials (sorted) that some shape of ``pool`` has, within ``allowed`` (None: all)."""
    return sorted({m for s in pool for m in s.materials if allowed is None or m in allowed})


@functools.lru_cache(maxsize=4)
def _default_shapes() -> tuple:
    from ..geometry.shapes import default_shape_names

    return tuple(_shape(name, None) for name in default_shape_names())


def resolve_objects(scene: SceneConfig, *, seed: int = 0, framework: Framework | None = None) -> list[ResolvedObject]:
    """Decide every object's shape, material, size and state (sampling from ``seed``)."""
    from ..materials import get_material

    fw = framework or scene.build_framework()
    rng = scene_rng(scene, seed)
    resolved: list[ResolvedObject] = []
    for i, obj in enumerate(scene.objects):
        shape = _shape(obj.shape, obj.size_m)
        if obj.support is not None and obj.support not in fw.supports:
            raise ConfigError(f"'{scene.name}.objects[{i}].support' must be one of {sorted(fw.supports)}; got {obj.support!r}")
        material = get_material(obj.material or shape.primary_material)
        size = obj.size_m if obj.size_m is not None else shape.default_size_m
        resolved.append(ResolvedObject(
            name=f"{i}_{shape.name}", shape=shape, material=material, size_m=float(size), position_m=obj.position_m,
            support=obj.support, xy_m=obj.xy_m, drop_height_m=obj.drop_height_m,
            rotation=_euler_xyz_deg(obj.orientation_deg), linear_velocity_m_s=obj.linear_velocity_m_s,
            angular_velocity_rad_s=obj.angular_velocity_rad_s, collision=obj.collision, sampled=False,
        ))
    if scene.sample is not None:
        sample = scene.sample
        if sample.support not in fw.supports:
            raise ConfigError(f"'{scene.name}.sample.support' must be one of {sorted(fw.supports)}; got {sample.support!r}")
        support = fw.supports[sample.support]
        allowed = set(support.size_classes) & set(sample.size_classes or support.size_classes)
        if not allowed:
            raise ConfigError(
                f"'{scene.name}.sample.size_classes' {list(sample.size_classes or [])} are not realistic on "
                f"'{support.name}' (allowed: {list(support.size_classes)})"
            )
        pool = [s for s in _default_shapes() if s.size_class in allowed
                and (sample.categories is None or s.category in sample.categories)]
        if sample.materials is not None:
            pool = [s for s in pool if set(s.materials) & set(sample.materials)]
        if not pool:
            raise ConfigError(f"no default shape matches '{scene.name}.sample' (size classes {sorted(allowed)})")
        # the paper's first constraint: objects of one scene share a size class (that of a first shape
        # drawn uniformly, so every shape is equally likely to lead a scene; under balance 'materials' that of
        # a shape drawn among those having a first, uniformly drawn, material)
        lead_material = None
        if sample.balance == "materials":
            lead_material = rng.choice(_pool_materials(pool, sample.materials))
            pool_m = [s for s in pool if lead_material in s.materials]
            size_class = pool_m[int(rng.integers(len(pool_m)))].size_class
        else:
            size_class = pool[int(rng.integers(len(pool)))].size_class
        pool = [s for s in pool if s.size_class == size_class]
        for k in range(sample.count):
            if sample.balance == "materials":
                name = lead_material if k == 0 else rng.choice(_pool_materials(pool, sample.materials))
                having = [s for s in pool if name in s.materials]
                shape = having[int(rng.integers(len(having)))]
                material = get_material(str(name))
            else:
                shape = pool[int(rng.integers(len(pool)))]
                choices = [m for m in shape.materials if sample.materials is None or m in sample.materials]
                material = get_material(choices[int(rng.integers(len(choices)))])
            size = float(rng.uniform(*shape.size_range_m))
            speed = float(rng.uniform(*sample.speed_m_s))
            heading = float(rng.uniform(0, 2 * np.pi))
            spin = float(rng.uniform(*sample.spin_rad_s))
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            resolved.append(ResolvedObject(
                name=f"{len(resolved)}_{shape.name}", shape=shape, material=material, size_m=size, position_m=None,
                support=sample.support, xy_m=None, drop_height_m=float(rng.uniform(*sample.drop_height_m)),
                rotation=_random_rotation(rng), linear_velocity_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                angular_velocity_rad_s=tuple(float(v) for v in spin * axis), collision="auto", sampled=True,
            ))
    return resolved
