"""Stage 2, physics: pybullet frameworks and simulation, impact events from contacts, scene configs."""

from __future__ import annotations

from .simulation import (  # noqa: F401
    StaticPart,
    Support,
    Framework,
    FRAMEWORKS,
    build_framework,
    BodySpec,
    Contacts,
    SimulationResult,
    collision_parts,
    simulate,
    DEFAULT_TIME_STEP_S,
    GRAVITY_M_S2,
)
from .events import (  # noqa: F401
    ImpactEvent,
    detect_impacts,
    impact_order,
    hertz_contact_duration_s,
    MIN_APPROACH_SPEED_M_S,
)
from .strike import (  # noqa: F401
    StrikeConfig,
    apply_strike,
    STRIKERS,
)
from .scenes import (  # noqa: F401
    CameraConfig,
    ObjectConfig,
    SampleConfig,
    SceneConfig,
    ResolvedObject,
    load_scene,
    scenario_names,
    scenario_path,
    resolve_objects,
    TRANSFER_TIERS,
    SCENARIO_DIR,
)

__all__ = [
    "StaticPart",
    "Support",
    "Framework",
    "FRAMEWORKS",
    "build_framework",
    "BodySpec",
    "Contacts",
    "SimulationResult",
    "collision_parts",
    "simulate",
    "DEFAULT_TIME_STEP_S",
    "GRAVITY_M_S2",
    "ImpactEvent",
    "detect_impacts",
    "impact_order",
    "hertz_contact_duration_s",
    "MIN_APPROACH_SPEED_M_S",
    "StrikeConfig",
    "apply_strike",
    "STRIKERS",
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
