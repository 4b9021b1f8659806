"""Contact points -> impact events (the collision information of paper section 3.1).

pybullet reports every contact point of every step with the impulse it applied.
Per step and body pair the points are merged (impulse-weighted position and
normal, summed impulse).  A merged contact becomes an *impact* when

* the pair was not touching in the previous step and the contact points were
  approaching each other at least at ``min_approach_speed_m_s`` along the normal just
  before (velocities of the previous step, including rotation), or
* the pair was touching and the impulse rose by at least
  ``2 * m_eff * min_approach_speed_m_s`` over the previous step (a slap while
  sliding or tumbling),

where ``m_eff`` is the pair's reduced mass (the body's mass against static
scenery).  A body resting on a support keeps receiving ``m g dt`` per step and so
never re-triggers.  An object-object impact excites both objects: A along the
contact normal, B against it.

The contact duration follows Hertz's theory for a sphere of radius ``R`` on a
half-space (Johnson, *Contact Mechanics*, 1985, eq. 11.24):
``tau = 2.87 (m_eff^2 / (R E*^2 v))^(1/5)`` with ``1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2``,
``v`` the approach speed ``J / m_eff`` and ``R`` a quarter of the smaller object's size
(the local radius of curvature is not tracked), clamped to [10 us, 5 ms].
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from ..materials import Material
from .simulation import STATIC_BODY, SimulationResult

__all__ = ["ImpactEvent", "detect_impacts", "hertz_contact_duration_s", "impact_order", "MIN_APPROACH_SPEED_M_S"]

MIN_APPROACH_SPEED_M_S = 0.05


@dataclasses.dataclass(frozen=True)
class ImpactEvent:
    """One impact on one body (world frame at the impact step, SI units)."""

    time_s: float
    body: int
    other: int  # another body's index, or -1 for static scenery
    other_name: str
    point_world_m: tuple[float, float, float]
    direction_world: tuple[float, float, float]  # the force on `body`, unit vector
    impulse_ns: float
    contact_duration_s: float
    #: The strike lever (:mod:`synth.physics.strike`): the striker whose contact model gave ``contact_duration_s``
    #: ('drop': the Hertz contact above), its hardness in [0, 1] (None for 'drop'), and whether this impact is
    #: the weaker second hit of a double hit.  ``striker`` None: the lever is off, and ``to_json`` leaves the
    #: three out (the labels of a clip without the lever are today's).
    striker: str | None = None
    hardness: float | None = None
    double_hit: bool = False

    def to_json(self) -> dict:
        values = dataclasses.asdict(self)
        if self.striker is None:
            for key in ("striker", "hardness", "double_hit"):
                values.pop(key)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in values.items()}


def hertz_contact_duration_s(*, reduced_mass_kg: float, radius_m: float, material_a: Material, material_b: Material,
                             approach_speed_m_s: float) -> float:
    """Hertzian contact time of a sphere on a half-space, clamped to [1e-5, 5e-3] s."""
    e_star = 1.0 / ((1 - material_a.poisson_ratio**2) / material_a.youngs_modulus_pa
                    + (1 - material_b.poisson_ratio**2) / material_b.youngs_modulus_pa)
    speed = max(approach_speed_m_s, 1e-3)
    tau = 2.87 * (reduced_mass_kg**2 / (radius_m * e_star**2 * speed)) ** 0.2
    return float(min(max(tau, 1e-5), 5e-3))


def detect_impacts(
    sim: SimulationResult,
    *,
    masses_kg: Sequence[float],
    sizes_m: Sequence[float],
    materials: Sequence[Material],
    static_material: Material,
    min_approach_speed_m_s: float = MIN_APPROACH_SPEED_M_S,
) -> list[ImpactEvent]:
    """Impact events of a simulation, sorted by time then body (see the module docstring for the rules)."""
    c = sim.contacts
    if len(c) == 0:
        return []
    masses = np.asarray(masses_kg, dtype=np.float64)
    # merge the contact points of each (step, pair)
    keys = np.stack([c.step, c.body_a, c.body_b], axis=1)
    order = np.lexsort((c.body_b, c.body_a, c.step))
    keys = keys[order]
    boundaries = np.flatnonzero(np.any(np.diff(keys, axis=0) != 0, axis=1)) + 1
    starts = np.concatenate([[0], boundaries])
    impulse = c.impulse_ns[order]
    totals = np.add.reduceat(impulse, starts)
    w = (impulse / np.repeat(totals, np.diff(np.append(starts, len(order)))))[:, None]
    normals = np.add.reduceat(w * c.normal_on_b[order], starts, axis=0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points_a = np.add.reduceat(w * c.point_on_a_m[order], starts, axis=0)
    points_b = np.add.reduceat(w * c.point_on_b_m[order], starts, axis=0)
    first = order[starts]
    merged = {
        (int(step), int(a), int(b)): (float(total), point_a, point_b, normal, str(name))
        for step, a, b, total, point_a, point_b, normal, name in zip(
            c.step[first], c.body_a[first], c.body_b[first], totals, points_a, points_b, normals, c.static_name[first])
    }
    events: list[ImpactEvent] = []
    for (step, a, b), (impulse, point_a, point_b, normal, static_name) in sorted(merged.items()):
        if b == STATIC_BODY:
            m_eff = masses[a]
        else:
            m_eff = masses[a] * masses[b] / (masses[a] + masses[b])
        threshold = m_eff * min_approach_speed_m_s
        previous = merged.get((step - 1, a, b))
        if previous is None:
            closing = sim.point_velocity(step - 1, a, point_a) - sim.point_velocity(step - 1, b, point_b)
            trigger = -float(closing @ normal) >= min_approach_speed_m_s
        else:
            trigger = impulse - previous[0] >= 2.0 * threshold
        if not trigger:
            continue
        time_s = step * sim.time_step_s
        speed = impulse / m_eff
        material_b = static_material if b == STATIC_BODY else materials[b]
        size = sizes_m[a] if b == STATIC_BODY else min(sizes_m[a], sizes_m[b])
        tau = hertz_contact_duration_s(reduced_mass_kg=m_eff, radius_m=0.25 * size, material_a=materials[a],
                                       material_b=material_b, approach_speed_m_s=speed)
        name = static_name if b == STATIC_BODY else sim.body_names[b]
        events.append(ImpactEvent(time_s, a, b, name, tuple(map(float, point_a)), tuple(map(float, normal)),
                                  impulse, tau))
        if b != STATIC_BODY:
            events.append(ImpactEvent(time_s, b, a, sim.body_names[a], tuple(map(float, point_b)),
                                      tuple(float(-x) for x in normal), impulse, tau))
    events.sort(key=lambda e: (e.time_s, e.body, e.other))
    return events


def impact_order(n_bodies: int, bodies: Sequence[int], times_s: Sequence[float],
                 impulses_ns: Sequence[float]) -> tuple[int, ...]:
    """The bodies in the order the audio can tell apart: by first impact.

    ``bodies``, ``times_s`` and ``impulses_ns`` describe the impacts (one entry each, any order).
    Earliest first impact first; a tie (first impacts in the same time step) goes to the body whose
    first impact is the stronger (larger impulse: the louder one for equal objects), then to the lower
    index.  Bodies never hit follow in index order.  Returns a permutation of ``range(n_bodies)``.
    """
    if not (isinstance(n_bodies, (int, np.integer)) and n_bodies >= 0):
        raise ValueError(f"'n_bodies' must be a non-negative integer; got {n_bodies!r}")
    if not len(bodies) == len(times_s) == len(impulses_ns):
        raise ValueError(f"'bodies', 'times_s' and 'impulses_ns' must have one entry per impact; got lengths "
                         f"{len(bodies)}, {len(times_s)} and {len(impulses_ns)}")
    first: dict[int, tuple[float, float]] = {}
    for body, time_s, impulse in zip(bodies, times_s, impulses_ns):
        body = int(body)
        if not 0 <= body < n_bodies:
            raise ValueError(f"impact on body {body}, but there are {n_bodies} bodies")
        key = (float(time_s), -float(impulse))
        if body not in first or key < first[body]:
            first[body] = key
    hit = sorted(first, key=lambda b: (*first[b], b))
    return tuple(hit) + tuple(b for b in range(n_bodies) if b not in first)
