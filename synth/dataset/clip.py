"""One audio(-visual) clip of a scene: physics -> impacts -> modal sound at the listener.

Pipeline of :func:`synthesize_clip` (each stage timed in ``Clip.timings_s``):

1. *objects*: resolve shapes, materials, sizes and placements from the scene and seed;
2. *physics*: pybullet at the scene's time step until every body rests or the clip ends;
3. *events*: contact points -> impacts (:mod:`synth.physics.events`);
4. *modal*: a modal model only for objects that were hit (tet mesh and reference
   eigensolve cached per shape, nu and resolution; rescaled to material and size), with
   every mode up to the band its contacts need (``band_rule`` 'contacts': where the shortest
   contact's half-sine spectrum is 60 dB below its peak, capped at ``max_freq_hz`` or
   min(20 kHz, Nyquist)); ``mode_budget`` is a safety cap that warns, naming the object;
5. *transfer*: each mode's far-field amplitude towards the listener, per impact, in
   the object's frame at that instant (:mod:`synth.sound.radiation`), with ``1/r``
   attenuation and the propagation delay ``r / c`` added to the impact time;
6. *synthesis*: modal synthesis of every hit object, summed.

Two variety levers, each off unless the scene sets it (and then byte-identical to a clip without it): the
scene's ``material_variation`` draws each object's E, density and damping log-normally around its material's
values right after stage 1 (:func:`synth.materials.vary_material`; physics sees the varied density, the modal
model rescales the cached eigensolve exactly), and its ``strike`` turns the impacts of stage 3 into a striker's
(:func:`synth.physics.strike.apply_strike`: contact durations, double hits) before stage 4, so the band rule
sees the struck contacts, and adds the onset transient after stage 6 (:mod:`synth.sound.transient`).  Both are
recorded in the labels (``strike``, ``material_variation``; per object ``material_params``; per impact
``striker``, ``hardness``, ``double_hit``).

The audio is sound pressure (Pa, float32) for the ``compact`` and ``bem`` tiers and
the distance-attenuated sum of modal accelerations for ``none``; it is not
normalized, so loudness keeps its meaning across clips.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry.attributes import ATTRIBUTE_NAMES
from ..sound.audio import Impact, ModalTerms, modal_terms, needed_band_hz, synthesize_terms, write_wav
from ..cache import temporary_sibling_dir
from ..errors import ConfigError, ModeBudgetWarning, NoAudibleModesWarning
from ..physics.events import ImpactEvent, detect_impacts, impact_order
from ..physics.strike import apply_strike
from ..materials import get_material
from ..sound.modal import DEFAULT_MAX_FREQ_HZ, ModalModel, modal_model
from ..presets import BAND_DROP_DB
from ..physics.simulation import (BodySpec, InterpenetrationError, SimulationResult, collision_parts, hull_topologies,
                                  simulate)
from ..physics.scenes import ResolvedObject, SceneConfig, resolve_objects
from ..geometry.tetmesh import tetrahedralize

__all__ = ["ObjectLabel", "Clip", "ClipPlan", "labels_object_order", "SimulatedScene", "simulate_scene", "plan_clip",
           "finish_clip", "synthesize_clip", "write_clip", "SPEED_OF_SOUND_M_S", "ATTRIBUTE_NAMES"]

SPEED_OF_SOUND_M_S = 343.0


@dataclasses.dataclass(frozen=True)
class ObjectLabel:
    """Ground truth of one object in a clip."""

    name: str
    shape: str
    category: str
    super_category: str
    material: str
    attributes: dict[str, bool]
    size_class: str
    size_m: float
    mass_kg: float
    n_impacts: int
    n_modes: int
    #: The band this object's contacts needed (``band_rule``; 0 when it was not hit) and how far its modes reach.
    needed_band_hz: float = 0.0
    modes_reach_hz: float = 0.0
    #: The mode budget stopped the modes below ``needed_band_hz`` (a ModeBudgetWarning named the object).
    band_cut: bool = False
    #: With material variation: the object's drawn E, density and damping parameters (None: the table's;
    #: then the labels leave the key out).
    material_params: dict | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class Clip:
    """A synthesized clip: mono ``audio`` (n_samples,) float32 at ``sample_rate_hz`` and its labels."""

    audio: np.ndarray
    sample_rate_hz: int
    objects: tuple[ObjectLabel, ...]
    scenario: str
    seed: int
    events: tuple[ImpactEvent, ...]
    transfer: str
    simulation: SimulationResult
    timings_s: dict[str, float]
    body_meshes: tuple = ()  # trimesh.Trimesh per object, body frame (origin at the centre of mass)
    framework: Any = None  # synth.physics.simulation.Framework
    camera: Any = None  # synth.physics.scenes.CameraConfig
    frames: np.ndarray | None = None  # (n_frames, height, width, 3) uint8 once rendered
    fidelity: dict = dataclasses.field(default_factory=dict)  # preset name and knob values (SceneConfig.fidelity)
    #: The variety levers' records, only those that were on: ``strike`` (the drawn striker, hardness, transient
    #: level and the config) and ``material_variation`` (the config); empty when both are off.
    variety: dict = dataclasses.field(default_factory=dict)
    #: What the recording chain drew (:func:`synth.sound.chain.apply_chain`'s parameters); None for a dry clip.
    chain: dict | None = None

    def with_frames(self, *, fps: float = 30.0, resolution: tuple[int, int] = (224, 224), **render_options) -> "Clip":
        """This clip with ``frames`` rendered (options as :func:`render_clip_frames`); the video knobs join ``fidelity``."""
        frames = render_clip_frames(self, fps=fps, resolution=resolution, **render_options)
        fidelity = {**self.fidelity, "video_fps": float(fps), "video_resolution": [int(v) for v in resolution]}
        return dataclasses.replace(self, frames=frames, fidelity=fidelity)

    @property
    def duration_s(self) -> float:
        return self.audio.shape[0] / self.sample_rate_hz

    @property
    def object_order(self) -> tuple[int, ...]:
        """Indices into ``objects`` by first impact (:func:`synth.physics.events.impact_order`): the order
        the audio can tell apart, which slot targets use; ``objects`` itself stays in sampling order."""
        return impact_order(len(self.objects), [e.body for e in self.events], [e.time_s for e in self.events],
                            [e.impulse_ns for e in self.events])

    def labels(self) -> dict[str, Any]:
        labels = {
            "scenario": self.scenario,
            "seed": self.seed,
            "sample_rate_hz": self.sample_rate_hz,
            "duration_s": self.duration_s,
            "transfer": self.transfer,
            "rest_time_s": self.simulation.rest_time_s,
            "fidelity": _fidelity_labels(self.fidelity),
            "objects": [_object_labels(o) for o in self.objects],
            "object_order": list(self.object_order),
            "events": [e.to_json() for e in self.events],
            **({"chain": self.chain} if self.chain is not None else {}),
        }
        labels.update(self.variety)
        return labels


def labels_object_order(labels: dict) -> tuple[int, ...]:
    """A ``labels.json``'s ``object_order``; for labels written before it existed, computed from its events."""
    if "object_order" in labels:
        return tuple(int(i) for i in labels["object_order"])
    events = labels.get("events", ())
    return impact_order(len(labels["objects"]), [e["body"] for e in events], [e["time_s"] for e in events],
                        [e["impulse_ns"] for e in events])


def _object_labels(label: ObjectLabel) -> dict[str, Any]:
    values = dataclasses.asdict(label)
    if values["material_params"] is None:  # no material variation: today's labels
        del values["material_params"]
    return values


def _fidelity_labels(fidelity: dict) -> dict:
    """``fidelity`` plus ``differs_from_preset``: the knobs whose value is not the named preset's."""
    labels = dict(fidelity)
    if fidelity.get("preset"):
        from ..presets import load_preset

        reference = load_preset(fidelity["preset"]).knobs()
        labels["differs_from_preset"] = sorted(k for k, v in fidelity.items() if k in reference and v != reference[k])
    return labels


def _shape_attributes(shape) -> dict[str, bool]:
    attributes = shape.attributes
    if hasattr(attributes, "as_dict"):
        values = attributes.as_dict()
    elif dataclasses.is_dataclass(attributes):
        values = dataclasses.asdict(attributes)
    else:
        values = dict(attributes)
    return {name: bool(values[name]) for name in ATTRIBUTE_NAMES}


@dataclasses.dataclass(frozen=True, eq=False)
class _Body:
    obj: ResolvedObject
    mesh_com: np.ndarray  # centre of mass in the scaled shape's frame (= the modal model's frame)
    mass_kg: float
    spec: BodySpec
    local_mesh: Any  # trimesh in the body frame


#: Placements tried for sampled positions before an overlap with the scenery is an error.
PLACEMENT_ATTEMPTS = 20


def _place(objects: list[ResolvedObject], framework, scene: SceneConfig, seed: int, attempt: int = 0) -> list[_Body]:
    entropy = [int(seed), zlib.crc32(scene.name.encode()), 1] + ([attempt] if attempt else [])
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    bodies: list[_Body] = []
    placed: list[tuple[np.ndarray, float]] = []  # (centre, bounding radius) of support-placed objects
    for obj in objects:
        mesh = obj.shape.scaled_mesh(size_m=obj.size_m)
        com = np.asarray(mesh.center_mass)
        local = np.asarray(mesh.vertices) - com
        mass = float(obj.material.density_kg_m3 * abs(mesh.volume))
        inertia = np.diag(np.asarray(mesh.moment_inertia)) * obj.material.density_kg_m3
        unit_parts, _ = collision_parts(_unit_com_mesh(obj.shape), method=obj.collision,
                                        max_vertices=scene.hull_max_vertices)
        parts = tuple(p * obj.size_m for p in unit_parts)
        if obj.position_m is not None:
            position = np.asarray(obj.position_m, dtype=np.float64)
        else:
            support = framework.supports[obj.support]
            # the collision parts (a hull or VHACD's pieces) may reach beyond the mesh: place by both
            hull_points = np.concatenate([local, *parts])
            lowest = float((hull_points @ obj.rotation.T)[:, 2].min())
            radius = float(np.linalg.norm(hull_points, axis=1).max())
            z = support.z_m + obj.drop_height_m - lowest + 1e-4
            for attempt in range(60):
                if obj.xy_m is not None:
                    xy = np.asarray(obj.xy_m)
                else:
                    xy = np.array([rng.uniform(*support.x_range_m), rng.uniform(*support.y_range_m)])
                position = np.array([xy[0], xy[1], z])
                if all(np.linalg.norm(position - c) > radius + r for c, r in placed) or obj.xy_m is not None:
                    break
                if attempt % 10 == 9:
                    z += radius  # crowded: drop from higher
            placed.append((position, radius))
        w, x, y, zq = _matrix_to_quat_wxyz(obj.rotation)
        spec = BodySpec(obj.name, parts, mass, tuple(float(v) for v in inertia), obj.material.friction,
                        obj.material.restitution, tuple(float(v) for v in position), (x, y, zq, w),
                        obj.linear_velocity_m_s, obj.angular_velocity_rad_s,
                        convex_hulls=hull_topologies(unit_parts) if len(unit_parts) > 1 else None)
        mesh.apply_translation(-com)
        bodies.append(_Body(obj, com, mass, spec, mesh))
    return bodies


def _sampled_xy(obj: ResolvedObject) -> bool:
    return obj.position_m is None and obj.xy_m is None


def _unit_com_mesh(shape):
    mesh = shape.mesh
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def _matrix_to_quat_wxyz(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of the rotation matrix ``r`` (3, 3), Shepperd's branches.

    Not ``Rotation.from_matrix(r).as_quat(scalar_first=True)``: scipy's branch choice and normalization differ
    in the last bit (up to 3e-16 besides the sign), and this is pybullet's initial orientation, whose contacts
    amplify that into different audio.
    """
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    q = np.array([w, x, y, z])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)  # type: ignore[return-value]


def _far_field(model: ModalModel, tier: str, center_m: np.ndarray):
    """A function directions (n, 3) in the object frame -> far-field amplitudes (n, n_modes),
    phase referred to ``center_m`` (the centre of mass, from which distances and directions are taken)."""
    if tier == "none":
        omega2 = model.angular_frequencies_rad_s**2
        return lambda directions: np.broadcast_to(-omega2, (len(directions), model.n_modes)).astype(np.complex128)
    from ..sound.radiation import compute_transfer

    if tier == "cached":  # referred to the bounding-box centre: shift the phase to center_m
        transfer = compute_transfer(model, tier=tier)
        shift = np.asarray(center_m, dtype=np.float64) - transfer.center_m
        k = transfer.wavenumbers_rad_m
        return lambda directions: transfer.far_field(directions) * np.exp(-1j * np.outer(directions @ shift, k))
    transfer = compute_transfer(model, tier=tier, center_m=center_m)
    return transfer.far_field


@dataclasses.dataclass(frozen=True, eq=False)
class SimulatedScene:
    """A scene after its physics: the bodies placed, the simulation and its impacts (stages 1-3)."""

    scene: SceneConfig
    seed: int
    framework: Any
    bodies: list
    sim: SimulationResult
    events: tuple
    timings_s: dict
    #: The variety levers that were on (``strike``, ``material_variation``: what the clip's labels record) and
    #: each body's drawn material parameters (None without material variation).
    variety: dict = dataclasses.field(default_factory=dict)
    material_params: tuple = ()

    @property
    def strike(self):
        """The scene's strike config when the lever is on (else None)."""
        strike = self.scene.strike
        return strike if strike is not None and not strike.is_off else None

    def hits(self, index: int) -> list:
        """The impacts on body ``index``."""
        return [e for e in self.events if e.body == index]

    @property
    def band_cap_hz(self) -> float:
        scene = self.scene
        return min(DEFAULT_MAX_FREQ_HZ, scene.sample_rate_hz / 2.0) if scene.max_freq_hz is None else scene.max_freq_hz

    def needed_band_hz(self, index: int) -> float:
        """The band body ``index``'s contacts need under the scene's ``band_rule`` (0 when it was not hit)."""
        hits = self.hits(index)
        if not hits:
            return 0.0
        return needed_band_hz([e.contact_duration_s for e in hits],
                              drop_db=BAND_DROP_DB if self.scene.band_rule == "contacts" else None,
                              band_cap_hz=self.band_cap_hz)


def simulate_scene(scene: SceneConfig, *, seed: int = 0) -> SimulatedScene:
    """Stages 1-3 of :func:`synthesize_clip`: objects, physics and impacts, no sound."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    framework = scene.build_framework()
    objects = resolve_objects(scene, seed=seed, framework=framework)
    variety: dict[str, Any] = {}
    material_params: list[dict | None] = [None] * len(objects)
    variation = scene.material_variation
    if variation is not None and not variation.is_off:
        objects, material_params = _vary_materials(objects, variation, scene, seed)
        variety["material_variation"] = variation.to_json()
    static_material = get_material(scene.static_material)
    timings["objects"] = time.perf_counter() - t0

    timings["physics"] = 0.0
    for attempt in range(PLACEMENT_ATTEMPTS):
        t0 = time.perf_counter()
        bodies = _place(objects, framework, scene, seed, attempt)  # collision shapes (VHACD, cached) included
        t1 = time.perf_counter()
        timings["objects"] += t1 - t0
        t0 = t1
        try:
            sim = simulate(framework, [b.spec for b in bodies], duration_s=scene.duration_s,
                           time_step_s=scene.time_step_s, static_friction=static_material.friction,
                           static_restitution=static_material.restitution)
            break
        except InterpenetrationError as exc:
            # a sampled position can overlap nearby scenery (a large object next to a desk): draw again;
            # objects the scene placed itself keep the error
            if attempt == PLACEMENT_ATTEMPTS - 1 or not all(_sampled_xy(objects[i]) for i in exc.bodies):
                raise
        finally:
            timings["physics"] += time.perf_counter() - t0

    t0 = time.perf_counter()
    events = detect_impacts(sim, masses_kg=[b.mass_kg for b in bodies], sizes_m=[b.obj.size_m for b in bodies],
                            materials=[b.obj.material for b in bodies], static_material=static_material)
    strike = scene.strike if scene.strike is not None and not scene.strike.is_off else None
    if strike is not None:  # before the modal stage: the band rule sees the struck contacts
        events, summary = apply_strike(events, strike, seed=seed, scene_name=scene.name, duration_s=scene.duration_s)
        variety["strike"] = {**summary, "config": strike.to_json()}
    timings["events"] = time.perf_counter() - t0
    return SimulatedScene(scene, int(seed), framework, bodies, sim, tuple(events), timings, variety,
                          tuple(material_params))


def object_model(scene: SceneConfig, body, band_hz: float) -> ModalModel:
    """The modal model a clip of ``scene`` uses for ``body`` (a :class:`SimulatedScene` body) whose contacts need
    ``band_hz`` (its budget and no-mode warnings silenced: the clip names the object in its own)."""
    tet = tetrahedralize(body.obj.shape.mesh, backend=scene.tet_backend, resolution=scene.tet_resolution)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoAudibleModesWarning)
        warnings.simplefilter("ignore", ModeBudgetWarning)
        return modal_model(tet, body.obj.material, size_m=body.obj.size_m, max_freq_hz=band_hz,
                           mode_budget=scene.mode_budget, sample_rate_hz=scene.sample_rate_hz, order=scene.tet_order)


@dataclasses.dataclass(frozen=True)
class ClipPlan:
    """A clip up to its sound: the physics, the labels and each sounding object's :class:`ModalTerms`.

    :func:`plan_clip` makes it; :func:`finish_clip` turns the sum of the objects' sounds into the :class:`Clip`
    (adding the strike's onset transient).  :func:`synthesize_clip` is the two with the NumPy synthesis between
    them; ``av_models.batched_synthesis`` synthesizes the terms of many plans at once in torch instead.
    """

    scene: SceneConfig
    seed: int
    tier: str
    object_terms: tuple[ModalTerms, ...]
    labels: tuple[ObjectLabel, ...]
    simulated: Any
    listener: np.ndarray
    timings_s: dict

    @property
    def n_samples(self) -> int:
        return int(round(self.scene.duration_s * self.scene.sample_rate_hz))


def plan_clip(scene: SceneConfig, *, seed: int = 0, transfer: str | None = None) -> ClipPlan:
    """Simulate ``scene`` with ``seed`` and prepare what each hit object contributes (see :class:`ClipPlan`)."""
    tier = transfer or scene.transfer
    simulated = simulate_scene(scene, seed=seed)
    framework, bodies, sim, events = simulated.framework, simulated.bodies, simulated.sim, list(simulated.events)
    timings = dict(simulated.timings_s)
    material_params = simulated.material_params or (None,) * len(bodies)

    listener = np.asarray(scene.listener(framework), dtype=np.float64)
    timings.update(modal=0.0, transfer=0.0, synthesis=0.0)
    labels, object_terms = [], []
    for index, body in enumerate(bodies):
        hits = [e for e in events if e.body == index]
        n_modes, band_hz, reach_hz, band_cut = 0, 0.0, 0.0, False
        if hits:  # only objects that collide get a modal model
            t0 = time.perf_counter()
            band_hz = simulated.needed_band_hz(index)
            model = object_model(scene, body, band_hz)
            timings["modal"] += time.perf_counter() - t0
            n_modes = model.n_modes
            reach_hz = float(model.frequencies_hz[-1]) if n_modes else 0.0
            band_cut = model.budget_limited
            if band_cut:  # one warning per object, naming it and the band its contacts needed
                warnings.warn(
                    f"scene {scene.name!r} (seed {seed}): object '{body.obj.name}' ({body.obj.shape.name}, "
                    f"{body.obj.material.name}, {body.obj.size_m:.3g} m): the mode budget {scene.mode_budget} was "
                    f"reached at {reach_hz:.0f} Hz, below the {band_hz:.0f} Hz its contacts excite; raise "
                    "mode_budget to cover the band", ModeBudgetWarning, stacklevel=3)
            if not n_modes:  # one warning per object, naming it (modal_model's own warning does not)
                warnings.warn(
                    f"scene {scene.name!r} (seed {seed}): object '{body.obj.name}' ({body.obj.shape.name}, "
                    f"{body.obj.material.name}, {body.obj.size_m:.3g} m) has no mode in the audible band "
                    f"[{model.band_hz[0]:g}, {model.band_hz[1]:g}] Hz and is silent in this clip",
                    NoAudibleModesWarning, stacklevel=3)
            if n_modes:
                t0 = time.perf_counter()
                far_field = _far_field(model, tier, body.mesh_com)
                impacts, directions, distances = [], [], []
                for event in hits:
                    position, rotation = sim.pose_at(event.time_s)
                    x, r = position[index], rotation[index]
                    point = r.T @ (np.asarray(event.point_world_m) - x) + body.mesh_com
                    direction = r.T @ np.asarray(event.direction_world)
                    offset = listener - x
                    distance = float(np.linalg.norm(offset))
                    distances.append(distance)
                    directions.append(r.T @ offset / distance)
                    impacts.append(Impact(time_s=event.time_s + distance / SPEED_OF_SOUND_M_S,
                                          impulse_ns=event.impulse_ns, direction=tuple(direction),
                                          point=tuple(point), contact_duration_s=event.contact_duration_s))
                per_impact = far_field(np.asarray(directions)) / np.asarray(distances)[:, None]
                timings["transfer"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                object_terms.append(modal_terms(model, impacts, sample_rate_hz=scene.sample_rate_hz,
                                                duration_s=scene.duration_s, quantity="displacement",
                                                mode_transfer=per_impact))
                timings["synthesis"] += time.perf_counter() - t0
        shape = body.obj.shape
        labels.append(ObjectLabel(
            name=body.obj.name, shape=shape.name, category=shape.category, super_category=shape.super_category,
            material=body.obj.material.name, attributes=_shape_attributes(shape), size_class=shape.size_class,
            size_m=body.obj.size_m, mass_kg=body.mass_kg, n_impacts=len(hits), n_modes=n_modes,
            needed_band_hz=band_hz, modes_reach_hz=reach_hz, band_cut=band_cut, material_params=material_params[index],
        ))
    return ClipPlan(scene=scene, seed=int(seed), tier=tier, object_terms=tuple(object_terms), labels=tuple(labels),
                    simulated=simulated, listener=listener, timings_s=timings)


def finish_clip(plan: ClipPlan, object_samples) -> Clip:
    """The :class:`Clip` of ``plan``, given each of its ``object_terms``' float32 samples (in that order)."""
    scene, seed, simulated = plan.scene, plan.seed, plan.simulated
    bodies, sim, events, framework = simulated.bodies, simulated.sim, list(simulated.events), simulated.framework
    strike, variety = simulated.strike, dict(simulated.variety)
    timings = dict(plan.timings_s)
    audio = np.zeros(plan.n_samples, dtype=np.float64)
    samples = list(object_samples)
    if len(samples) != len(plan.object_terms):
        raise ConfigError(f"finish_clip: {len(samples)} object sounds for {len(plan.object_terms)} sounding objects")
    for sound in samples:
        audio += np.asarray(sound, dtype=np.float32).astype(np.float64)
    if strike is not None and strike.transient is not None:
        t0 = time.perf_counter()
        audio += _onset_transient(audio, events, bodies, sim, plan.listener, strike,
                                  variety["strike"]["transient_level_db"], scene, seed)
        timings["synthesis"] += time.perf_counter() - t0
    if not np.all(np.isfinite(audio)):
        raise ConfigError(f"scene {scene.name!r} (seed {seed}) produced non-finite audio")
    return Clip(audio.astype(np.float32), scene.sample_rate_hz, plan.labels, scene.name, int(seed), tuple(events),
                plan.tier, sim, timings, tuple(b.local_mesh for b in bodies), framework, scene.camera_or_default(framework),
                fidelity={**scene.fidelity(), "transfer": plan.tier, "damping_models": {b.obj.material.name: b.obj.material.damping_model for b in bodies}},
                variety=variety)


def synthesize_clip(scene: SceneConfig, *, seed: int = 0, transfer: str | None = None) -> Clip:
    """Simulate ``scene`` with ``seed`` and synthesize what the listener hears (see the module docstring):
    :func:`plan_clip`, each object's sound in NumPy (:func:`synth.sound.audio.synthesize_terms`), :func:`finish_clip`."""
    plan = plan_clip(scene, seed=seed, transfer=transfer)
    t0 = time.perf_counter()
    samples = [synthesize_terms(terms) for terms in plan.object_terms]
    plan.timings_s["synthesis"] += time.perf_counter() - t0
    return finish_clip(plan, samples)


def _vary_materials(objects: list[ResolvedObject], variation, scene: SceneConfig,
                    seed: int) -> tuple[list[ResolvedObject], list[dict]]:
    """Each object with its material drawn under ``variation`` (one stream per clip, its own: the placement and
    the objects' draws do not move), and the drawn parameters per object."""
    from ..materials import vary_material

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(scene.name.encode()), 2]))
    varied, params = [], []
    for obj in objects:
        material, values = vary_material(obj.material, variation, rng)
        varied.append(dataclasses.replace(obj, material=material))
        params.append(values)
    return varied, params


def _onset_transient(audio: np.ndarray, events, bodies, sim: SimulationResult, listener: np.ndarray, strike,
                     level_db: float, scene: SceneConfig, seed: int) -> np.ndarray:
    """The strike's onset transient (:mod:`synth.sound.transient`), scaled so that its peak is ``level_db`` relative
    to the modal sound's peak ``max |audio|`` (zero when the modal sound is silent)."""
    from ..physics.strike import strike_streams
    from ..sound.transient import contact_transient

    peak = float(np.max(np.abs(audio))) if audio.size else 0.0
    if not events or peak == 0.0:
        return np.zeros_like(audio)
    times, taus, weights = [], [], []
    for event in events:
        position, _ = sim.pose_at(event.time_s)
        distance = max(float(np.linalg.norm(listener - position[event.body])), 1e-3)
        times.append(event.time_s + distance / SPEED_OF_SOUND_M_S)
        taus.append(event.contact_duration_s)
        weights.append(event.impulse_ns / (bodies[event.body].mass_kg * distance))
    transient = contact_transient(times_s=times, contact_durations_s=taus, weights=weights, n_samples=audio.shape[0],
                                  sample_rate_hz=scene.sample_rate_hz, kind=strike.transient,
                                  rng=strike_streams(seed, scene.name)[3])
    top = float(np.max(np.abs(transient)))
    if top == 0.0:
        return transient
    return transient * (10.0 ** (level_db / 20.0) * peak / top)


def render_clip_frames(clip: Clip, *, fps: float = 30.0, resolution: tuple[int, int] = (224, 224),
                       appearance: str = "textured", platform: str | None = None,
                       frame_indices=None, **look) -> np.ndarray:
    """Video frames of a clip, ``(n_frames, height, width, 3) uint8`` (see :func:`synth.image.render.render_frames`;
    ``frame_indices`` renders only those frames; ``look``: its ``camera_offsets_m``, ``key_light_scale``,
    ``light_color_srgb`` and ``backdrop``)."""
    from ..physics.simulation import quaternions_to_matrices
    from ..image.render import RenderObject, render_frames

    sim = clip.simulation
    objects = [RenderObject(mesh=m, material=o.material) for m, o in zip(clip.body_meshes, clip.objects)]
    return render_frames(
        objects=objects, static_meshes=[part.trimesh() for part in clip.framework.parts], times_s=sim.times_s,
        positions_m=sim.positions_m, rotations=quaternions_to_matrices(sim.orientations_xyzw),
        camera_position_m=clip.camera.position_m, camera_look_at_m=clip.camera.look_at_m,
        fov_deg=clip.camera.fov_deg, duration_s=clip.duration_s, fps=fps, resolution=resolution,
        appearance=appearance, platform=platform, frame_indices=frame_indices, **look,
    )


def render_clip_video(clip: Clip, path: str | Path, *, fps: float = 30.0, resolution: tuple[int, int] = (224, 224),
                      appearance: str = "textured") -> Path:
    """Render the clip and write ``path`` (H.264 + AAC).  The mp4's audio track is peak-normalized to 0.9
    (AAC needs [-1, 1]); ``audio.wav`` keeps the physical, unnormalized signal."""
    from ..sound.audio import normalize_peak
    from ..image.video import write_video

    frames = render_clip_frames(clip, fps=fps, resolution=resolution, appearance=appearance)
    audio, _ = normalize_peak(clip.audio)
    return write_video(path, frames, fps=fps, audio=audio, sample_rate_hz=clip.sample_rate_hz)


def write_clip(clip: Clip, out_dir: str | Path, *, extra_files: dict[str, Path] | None = None) -> Path:
    """Write ``audio.wav`` (float32) and ``labels.json`` into ``out_dir`` atomically.

    The files are written into a temporary sibling folder which is renamed to ``out_dir``
    when complete; an existing ``out_dir`` is replaced only then.
    """
    out = Path(out_dir)
    scratch = temporary_sibling_dir(out)
    try:
        write_wav(scratch / "audio.wav", clip.audio, clip.sample_rate_hz)
        (scratch / "labels.json").write_text(json.dumps(clip.labels(), indent=1))
        for name, source in (extra_files or {}).items():
            shutil.move(str(source), scratch / name)
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            os.replace(out, old)
            os.replace(scratch, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(scratch, out)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    return out
