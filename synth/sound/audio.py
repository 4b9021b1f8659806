"""Impact sound synthesis from a modal model (paper eq. 4: decoupled damped oscillators).

Each mode i is a damped oscillator ``q_i'' + 2 zeta_i w_i q_i' + w_i^2 q_i = phi_i . f(t)``.
An impact of impulse J (N s) along unit direction d at a surface point gives the
modal impulse ``g_i = J d . phi_i(x)`` (phi interpolated on the closest boundary
triangle: barycentrically for linear tets, with the 6-node triangle's quadratic shape
functions at the same barycentric coordinates for quadratic tets).  The contact force is a half-sine pulse of duration tau and
unit integral; after the pulse the response is exactly that of an ideal impulse
weighted by the pulse's Laplace transform at the mode's complex pole ``s_i``::

    L_i = a^2 (1 + exp(-s_i tau)) / (2 (s_i^2 + a^2)),   a = pi / tau,

which is ~1 for ``w_i tau << 1`` and falls off above ``w_i ~ 2 pi / tau``: a soft,
long contact excites fewer high modes.  The free response is referred to the end of
the pulse, ``L_i exp(s_i tau) exp(s_i (t - t_k - tau))``: the weight ``L_i exp(s_i tau)``
has modulus <= 1, whereas ``L_i`` itself grows like ``exp(zeta_i w_i tau)`` (6e28 for a
20 kHz wood mode and a 5 ms contact, 3e73 for MDF), which the impulse response from the
pulse start turned into huge spikes during the contact, or Inf.  During the pulse the
response is the exact convolution of the half-sine with the mode's impulse response
(closed form, bounded by the impulse response).

The heard signal is ``y(t) = sum_i T_i q_i^(p)(t)`` where ``p`` is 0, 1 or 2 for
displacement, velocity or acceleration and ``T_i`` a per-mode transfer.  By default
it is the acceleration at a pickup point along a pickup direction (the first
impact's point and direction), like the contact microphone of the paper's
validation (section 4): ``T_i = d_p . phi_i(x_p)``, output in m/s^2.  An acoustic
transfer model (pressure per unit modal amplitude) can be passed as ``mode_transfer``.

Synthesis is block-wise and vectorized over modes and impacts: with ``z_i = exp(s_i/fs)``
the output of block b is ``Im(P @ S_b)`` where ``P[m, i] = z_i^m`` (one block) and
``S_b`` holds every mode's complex state at the block start; impacts inside a block
add their partial responses there and enter the state for the next block.  The
state recursion is a loop over blocks (not over impacts or modes).  float64
throughout, float32 output.  Modes whose damped frequency is at or above Nyquist are
never synthesized.

Output range and normalization.  :func:`synthesize_impacts` returns the physical
signal in float32, never normalized or clipped: m, m/s or m/s^2 at the pickup (times
the transfer's units; Pa for the acoustic tiers of :mod:`synth.dataset.clip`), so loudness
keeps its meaning across clips.  Its magnitude is linear in the impulse; over the
supported extremes (impulses 1e-9 ... 1e3 N s, E 1e5 ... 1e12 Pa, rho 10 ... 20,000
kg/m^3, sizes 1 mm ... 10 m) it stays far inside float32's range (< 1e30 against
3.4e38; ``tests/test_stability.py``), and a value that would not fit float32 makes
:func:`synthesize_impacts` raise :class:`~synth.errors.AudioError` rather than
return Inf.  Anything that needs [-1, 1] normalizes explicitly with
:func:`normalize_peak` (peak 0.9 by default; silence stays silent; NaN/Inf raise):
the ``strike`` command (unless ``--normalize none``), the mp4's AAC track and the
training data.  :func:`write_wav` stores samples as given: with the default
``FLOAT`` subtype nothing is clipped (a scene's ``audio.wav`` keeps Pa); integer PCM
subtypes clip to [-1, 1] (libsndfile), so normalize first.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

from ..cache import atomic_write
from ..errors import AudioError
from .modal import ModalModel

__all__ = [
    "Impact",
    "Pickup",
    "AudioClip",
    "contact_spectrum",
    "contact_band_edge_hz",
    "needed_band_hz",
    "modal_impulses",
    "surface_point_weights",
    "synthesize_impacts",
    "synthesize_impacts_naive",
    "ModalTerms",
    "modal_terms",
    "synthesize_terms",
    "normalize_peak",
    "default_duration_s",
    "write_wav",
]

_QUANTITIES = {"displacement": 0, "velocity": 1, "acceleration": 2}
_SFC_SET_ADD_PEAK_CHUNK = 0x1050  # libsndfile's sndfile.h


@dataclasses.dataclass(frozen=True)
class Impact:
    """One impact on an object.

    Parameters
    ----------
    time_s : float >= 0
        Start of the contact.
    impulse_ns : float >= 0
        Impulse J = integral of the contact force, N s.
    direction : (3,) array-like
        Direction of the force on the object (normalized here).  Default: into the surface.
    vertex : int, optional
        Node index where the force acts; or give ``point``.
    point : (3,) array-like, optional
        A point (metres, model frame); projected onto the closest boundary triangle.
    contact_duration_s : float >= 0, default=0
        Length of the half-sine force pulse (0: ideal impulse).
    """

    time_s: float
    impulse_ns: float
    direction: tuple[float, float, float] | None = None
    vertex: int | None = None
    point: tuple[float, float, float] | None = None
    contact_duration_s: float = 0.0

    def __post_init__(self) -> None:
        for name, value in (("time_s", self.time_s), ("impulse_ns", self.impulse_ns),
                            ("contact_duration_s", self.contact_duration_s)):
            if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value) and value >= 0):
                raise AudioError(f"'{name}' of Impact must be a finite number >= 0; got {value!r}")
        if (self.vertex is None) == (self.point is None):
            raise AudioError("an Impact needs exactly one of 'vertex' or 'point'")
        if self.direction is not None:
            d = np.asarray(self.direction, dtype=np.float64)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
                raise AudioError(f"'direction' of Impact must be a non-zero finite 3-vector; got {self.direction!r}")


@dataclasses.dataclass(frozen=True)
class Pickup:
    """Where and along which direction the default (contact-microphone) output is measured."""

    direction: tuple[float, float, float]
    vertex: int | None = None
    point: tuple[float, float, float] | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class AudioClip:
    """Mono audio: ``samples`` of shape (n_samples,) float32 at ``sample_rate_hz``."""

    samples: np.ndarray
    sample_rate_hz: int
    n_modes_synthesized: int = 0
    quantity: str = "acceleration"

    @property
    def duration_s(self) -> float:
        return self.samples.shape[0] / self.sample_rate_hz


def _half_sine_weight(s: np.ndarray, contact_duration_s: np.ndarray | float, *, at_end: bool) -> np.ndarray:
    """The unit-integral half-sine pulse's weight at complex frequencies ``s``, referred to the pulse's start
    (its Laplace transform ``L``) or, with ``at_end``, to its end (``L exp(s tau)``); 1 for a duration of 0."""
    s = np.asarray(s, dtype=np.complex128)
    tau = np.asarray(contact_duration_s, dtype=np.float64)
    s, tau = np.broadcast_arrays(s, tau)
    out = np.ones(s.shape, dtype=np.complex128)
    pos = tau > 0
    if np.any(pos):
        sp_, tp = s[pos], tau[pos]
        a = np.pi / tp
        denom = 2.0 * (sp_**2 + a**2)
        regular = np.abs(denom) > 1e-9 * a**2
        sign = 1.0 if at_end else -1.0
        value = np.empty_like(sp_)
        with np.errstate(over="ignore", invalid="ignore"):
            value[regular] = a[regular] ** 2 * (1.0 + np.exp(sign * sp_[regular] * tp[regular])) / denom[regular]
        # s -> +-i a: the l'Hopital limit is a^2 tau exp(-s tau) / (4 s) at the start, without exp(-s tau) at the end
        sing = ~regular
        value[sing] = -(a[sing] ** 2) * tp[sing] / (4.0 * sp_[sing])
        if not at_end:
            value[sing] *= np.exp(-sp_[sing] * tp[sing])
        out[pos] = value
    return out


def contact_spectrum(s: np.ndarray, contact_duration_s: np.ndarray | float) -> np.ndarray:
    """Laplace transform of a unit-integral half-sine pulse at complex frequencies ``s`` (1/s).

    Broadcasts ``s`` against ``contact_duration_s``; a duration of 0 gives 1 (ideal impulse).
    """
    return _half_sine_weight(s, contact_duration_s, at_end=False)


def contact_band_edge_hz(contact_duration_s: float, *, drop_db: float = 60.0) -> float:
    """The frequency above which a half-sine contact of this duration excites ``drop_db`` below its peak.

    The unit-integral half-sine of duration tau has ``|F(w)| = pi^2 |cos(w tau / 2)| / |pi^2 - (w tau)^2|``,
    1 at 0 Hz (its peak).  Above ``w tau = pi`` it stays under the envelope ``pi^2 / ((w tau)^2 - pi^2)``,
    which falls to ``r = 10^(-drop_db / 20)`` at ``f = sqrt(1 + 1/r) / (2 tau)``: about 15.8 / tau for
    60 dB (15.8 kHz for a 1 ms contact).  The envelope bounds every lobe, so no frequency above the
    returned one is excited more strongly.  An ideal impulse (tau = 0) excites every frequency: inf.
    """
    tau = float(contact_duration_s)
    if not (math.isfinite(tau) and tau >= 0):
        raise AudioError(f"contact_duration_s must be a finite number >= 0; got {contact_duration_s!r}")
    drop = float(drop_db)
    if not (math.isfinite(drop) and drop > 0):
        raise AudioError(f"drop_db must be a positive number of decibels; got {drop_db!r}")
    if tau == 0.0:
        return math.inf
    return math.sqrt(1.0 + 10.0 ** (drop / 20.0)) / (2.0 * tau)


def needed_band_hz(contact_durations_s: Sequence[float], *, drop_db: float | None, band_cap_hz: float) -> float:
    """The upper band edge a clip's object needs: its shortest contact's :func:`contact_band_edge_hz`, capped.

    ``band_cap_hz`` is the preset's ``max_freq_hz`` (or min(20 kHz, Nyquist)); ``drop_db=None`` means the
    fixed band (the cap itself).  Without contacts nothing is excited: the cap is returned.
    """
    cap = float(band_cap_hz)
    if not (math.isfinite(cap) and cap > 0):
        raise AudioError(f"band_cap_hz must be a positive number of Hz; got {band_cap_hz!r}")
    durations = [float(t) for t in contact_durations_s]
    if drop_db is None or not durations:
        return cap
    return min(cap, contact_band_edge_hz(min(durations), drop_db=drop_db))


def _pulse_end_weight(s: np.ndarray, contact_duration_s: np.ndarray) -> np.ndarray:
    """``contact_spectrum(s, tau) * exp(s tau)``: the half-sine pulse's weight referred to its end.

    Equals ``int_0^tau f(u) exp(s (tau - u)) du``, of modulus <= 1 for Re(s) <= 0 (no overflow,
    unlike the Laplace transform at the pulse start).  A duration of 0 gives 1.
    """
    return _half_sine_weight(s, contact_duration_s, at_end=True)


def _pulse_response(s, coeffs, times, taus, sample_rate_hz, n_samples, order, powers=None):
    """The exact response of every mode while each contact pulse lasts.

    For an impact at ``t_k`` with a unit-integral half-sine ``f(u) = (a/2) sin(a u)``, ``a = pi/tau``,
    mode i's (analytic) displacement per unit ``coeffs[k, i]`` is the convolution
    ``G_i(u) = int_0^u f(v) exp(s_i (u - v)) dv``, in closed form::

        G_i(u) = (a / 4i) [exp(i a u) A_i - exp(-i a u) B_i - exp(s_i u) (A_i - B_i)],
        A_i = 1 / (i a - s_i),  B_i = 1 / (-i a - s_i),

    with ``|G_i| <= 1``; its derivatives are ``f + s G`` and ``f' + s f + s^2 G``.  ``G_i(tau)`` is
    :func:`_pulse_end_weight`, so the free response that starts at ``t_k + tau`` continues it.
    Returns the sample indices ``t_k <= n / fs < t_k + tau`` and the values ``Im(sum_i ...)`` there.
    """
    pulsed = taus > 0
    if not np.any(pulsed) or n_samples == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    c, t0, tau = coeffs[pulsed], times[pulsed], taus[pulsed]
    first = np.ceil(t0 * sample_rate_hz - 1e-9).astype(np.int64)
    end = np.ceil((t0 + tau) * sample_rate_hz - 1e-9).astype(np.int64)  # as the free response's first sample
    counts = np.maximum(end - first, 0)
    n_max = int(counts.max()) if len(counts) else 0
    if n_max == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    m = np.arange(n_max)
    index = first[:, None] + m[None, :]  # (impacts, n_max)
    u = index / sample_rate_hz - t0[:, None]
    a = np.pi / tau
    ia = 1j * a[:, None]
    # a pole at exactly +-i a (a removable singularity of G): move it by 1e-7 a, far below any tolerance
    near_plus = np.abs(ia - s[None, :]) < 1e-7 * a[:, None]
    near_minus = np.abs(ia + s[None, :]) < 1e-7 * a[:, None]
    s_k = np.where(near_plus | near_minus, s[None, :] * (1.0 + 1e-7), s[None, :])  # (impacts, modes)
    big_a, big_b = 1.0 / (ia - s_k), 1.0 / (-ia - s_k)
    step = s / sample_rate_hz
    if powers is None or powers.shape[0] < n_max:
        powers = np.exp(m[:, None] * step[None, :])
    powers = powers[:n_max]
    u0 = u[:, 0]
    e_plus = np.exp(1j * a[:, None] * u)
    e_minus = np.exp(-1j * a[:, None] * u)
    force = 0.5 * a[:, None] * np.sin(a[:, None] * u)
    force_rate = 0.5 * a[:, None] ** 2 * np.cos(a[:, None] * u)
    weighted = c * s[None, :] ** order  # c s^p, (impacts, modes)
    quarter = a[:, None] / 4j
    total = quarter * (e_plus * np.sum(weighted * big_a, axis=1)[:, None]
                       - e_minus * np.sum(weighted * big_b, axis=1)[:, None])
    decaying = weighted * (big_a - big_b) * np.exp(s_k * u0[:, None])  # exp(s u) = exp(s u0) z^m
    total -= quarter * (powers @ decaying.T).T
    if order >= 1:
        total += force * np.sum(c * s[None, :] ** (order - 1), axis=1)[:, None]
    if order == 2:
        total += force_rate * np.sum(c, axis=1)[:, None]
    inside = (m[None, :] < counts[:, None]) & (index < n_samples) & (index >= 0)
    return index[inside], total.imag[inside]


def surface_point_weights(model: ModalModel, points: np.ndarray, *, candidates: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest boundary triangle of each point: node ids ``(n, 3)``, barycentric weights ``(n, 3)``, normals ``(n, 3)``.

    The search covers the triangles around the ``candidates`` nearest surface nodes (a KD-tree),
    exact for points on or near the surface, which is where contacts are.  For a model of quadratic
    tets (``tet_order`` 2) the node ids and weights are the closest triangle's six nodes ``(n, 6)``
    (corners, then the mid-edge nodes of its edges 01, 12, 20) and its quadratic shape functions at
    the barycentric coordinates of the closest point on the corners' flat triangle; the normals are
    the flat triangle's.
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise AudioError(f"points must be finite, of shape (n, 3); got shape {points.shape}")
    tree, nodes, incidence = model.surface_lookup
    faces = model.boundary_faces
    k = min(candidates, len(nodes))
    _, nearest = tree.query(model.to_lookup_coordinates(points), k=k)
    nearest = nodes[np.asarray(nearest).reshape(len(points), k)]
    # (n, k * max_valence), sorted so that ties go to the lowest face id; repeats are harmless
    candidates_per_point = np.sort(incidence[nearest].reshape(len(points), -1), axis=1)
    corners = model.vertices[faces[candidates_per_point.ravel()]]
    on = trimesh.triangles.closest_point(corners, np.repeat(points, candidates_per_point.shape[1], axis=0))
    squared = np.sum((on.reshape(len(points), -1, 3) - points[:, None, :]) ** 2, axis=2)
    best = np.argmin(squared, axis=1)
    face_of = candidates_per_point[np.arange(len(points)), best]
    closest = on.reshape(len(points), -1, 3)[np.arange(len(points)), best]
    tri = faces[face_of]
    weights = trimesh.triangles.points_to_barycentric(model.vertices[tri], closest)
    weights = np.clip(weights, 0.0, 1.0)
    weights /= weights.sum(axis=1, keepdims=True)
    corners = model.vertices[tri]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    if model.boundary_face_nodes is not None:
        from ..geometry.quadratic import p2_triangle_weights

        return model.boundary_face_nodes[face_of], p2_triangle_weights(weights), normals
    return tri, weights, normals


def _locate(model: ModalModel, vertices: list, points: list, directions: list) -> tuple[np.ndarray, np.ndarray]:
    """Mode shapes at each location ``(n, 3, n_modes)`` and unit force directions ``(n, 3)``.

    ``vertices[k]`` or ``points[k]`` is None for each k; a None direction means into the surface.
    """
    n_vertices = model.vertices.shape[0]
    per_node = model.mode_shapes.reshape(n_vertices, 3, -1)
    n = len(vertices)
    shapes = np.zeros((n, 3, model.n_modes))
    normals = np.zeros((n, 3))
    at_vertex = np.array([v is not None for v in vertices], dtype=bool)
    if at_vertex.any():
        ids = np.array([int(v) for v in vertices if v is not None])
        bad = (ids < 0) | (ids >= n_vertices)
        if bad.any():
            raise AudioError(f"vertex {ids[bad][0]} is out of range [0, {n_vertices})")
        shapes[at_vertex] = per_node[ids]
        normals[at_vertex] = model.vertex_normals[ids]
    if (~at_vertex).any():
        pts = np.array([p for p in points if p is not None], dtype=np.float64).reshape(-1, 3)
        tri, w, face_normals = surface_point_weights(model, pts)
        shapes[~at_vertex] = np.einsum("kc,kcdi->kdi", w, per_node[tri])
        normals[~at_vertex] = face_normals
    d = np.empty((n, 3))
    for k, direction in enumerate(directions):
        if direction is None:
            if not np.any(normals[k]):
                raise AudioError(f"vertex {vertices[k]} is not on the surface; give a direction or a surface vertex")
            d[k] = -normals[k]
        else:
            d[k] = direction
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return shapes, d


def modal_impulses(model: ModalModel, impacts: Sequence[Impact]) -> np.ndarray:
    """Modal impulses ``g[k, i] = J_k d_k . phi_i(x_k)``, shape (n_impacts, n_modes), kg^1/2 m/s."""
    if not impacts:
        return np.zeros((0, model.n_modes))
    shapes, d = _locate(model, [i.vertex for i in impacts], [i.point for i in impacts], [i.direction for i in impacts])
    impulses = np.array([i.impulse_ns for i in impacts], dtype=np.float64)
    return impulses[:, None] * np.einsum("kd,kdi->ki", d, shapes)


def default_duration_s(model: ModalModel, impacts: Sequence[Impact], *, drop_db: float = 60.0, max_tail_s: float = 10.0) -> float:
    """Last impact time plus the time for the slowest-decaying mode to fall by ``drop_db`` (capped)."""
    last = max((i.time_s + i.contact_duration_s for i in impacts), default=0.0)
    if model.n_modes == 0:
        return last + 0.1
    slowest = float(np.min(model.decay_rates_per_s))
    if not slowest > 0:  # an undamped mode never decays
        return last + max_tail_s
    tail = (drop_db / 20.0) * math.log(10.0) / slowest
    return last + min(tail, max_tail_s)


def _poles(model: ModalModel, keep: np.ndarray) -> np.ndarray:
    omega = model.angular_frequencies_rad_s[keep]
    zeta = model.damping_ratios[keep]
    return -zeta * omega + 1j * omega * np.sqrt(1.0 - zeta**2)


def _prepare(model, impacts, sample_rate_hz, duration_s, quantity, pickup, mode_transfer):
    if not (isinstance(sample_rate_hz, (int, np.integer)) and sample_rate_hz > 0):
        raise AudioError(f"sample_rate_hz must be a positive integer; got {sample_rate_hz!r}")
    if quantity not in _QUANTITIES:
        raise AudioError(f"quantity must be one of {sorted(_QUANTITIES)}; got {quantity!r}")
    impacts = list(impacts)
    if duration_s is None:
        duration_s = default_duration_s(model, impacts)
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise AudioError(f"duration_s must be > 0; got {duration_s!r}")
    n_samples = int(round(duration_s * sample_rate_hz))
    keep = model.damped_frequencies_hz < sample_rate_hz / 2.0
    if mode_transfer is not None:
        transfer = np.asarray(mode_transfer)
        if transfer.shape not in ((model.n_modes,), (len(impacts), model.n_modes)):
            raise AudioError(
                f"mode_transfer must have shape ({model.n_modes},) or (n_impacts={len(impacts)}, {model.n_modes}); "
                f"got {transfer.shape}"
            )
        if not np.all(np.isfinite(transfer)):
            raise AudioError("mode_transfer contains NaN or Inf")
    elif impacts or pickup is not None:
        where = impacts[0] if pickup is None else pickup
        shapes, d = _locate(model, [where.vertex], [where.point], [where.direction])
        transfer = d[0] @ shapes[0]
    else:
        transfer = np.zeros(model.n_modes)
    s = _poles(model, keep)
    omega_d = s.imag
    if impacts:
        gains = modal_impulses(model, impacts)[:, keep]
        taus = np.array([i.contact_duration_s for i in impacts], dtype=np.float64)
        starts = np.array([i.time_s for i in impacts], dtype=np.float64)
        coeffs = gains * transfer[..., keep] / omega_d[None, :]
        # after the pulse: q(t) = Im(c e^{s (t - t_k - tau)}) with c = g L e^{s tau} / w_d; derivatives multiply by s^p
        times = starts + taus
        weight = _pulse_end_weight(s[None, :], taus[:, None])
        amplitudes = coeffs * weight * (s ** _QUANTITIES[quantity])[None, :]
        pulses = (coeffs, starts, taus)
    else:
        times = np.zeros(0)
        amplitudes = np.zeros((0, int(keep.sum())), dtype=np.complex128)
        pulses = (amplitudes, times, times)
    return s, times, amplitudes, n_samples, int(keep.sum()), pulses


def _as_float32(out: np.ndarray) -> np.ndarray:
    """The float64 signal as float32; a value beyond float32's range is an error, never Inf."""
    with np.errstate(over="ignore", invalid="ignore"):
        samples = out.astype(np.float32)
    if not np.all(np.isfinite(samples)):
        bad = "NaN" if np.isnan(out).any() else f"{float(np.max(np.abs(out))):.3g}"
        raise AudioError(f"synthesized samples do not fit float32 (max |x| = {bad}); lower the impulse or transfer")
    return samples


@dataclasses.dataclass(frozen=True)
class ModalTerms:
    """What the synthesis of one object's impacts needs, with the model and the geometry already applied.

    The sound is ``Im(sum_k sum_i amplitudes[k, i] exp(poles[i] (t - times_s[k])))`` for ``t >= times_s[k]``
    (each impact's free response from the end of its contact), plus the exact forced response while each contact
    lasts (``pulse_coeffs``, ``pulse_starts_s``, ``pulse_durations_s``, ``order``: the time derivative of the
    quantity).  :func:`synthesize_terms` evaluates it in NumPy; ``av_models.batched_synthesis`` evaluates many
    at once in torch (CPU or CUDA).  Arrays: ``poles`` (n_modes,) complex; ``times_s`` (n_impacts,);
    ``amplitudes`` and ``pulse_coeffs`` (n_impacts, n_modes) complex; ``pulse_starts_s``, ``pulse_durations_s``
    (n_impacts,).
    """

    poles: np.ndarray
    times_s: np.ndarray
    amplitudes: np.ndarray
    pulse_coeffs: np.ndarray
    pulse_starts_s: np.ndarray
    pulse_durations_s: np.ndarray
    order: int
    n_samples: int
    sample_rate_hz: int

    @property
    def n_modes(self) -> int:
        return int(self.poles.shape[0])


def modal_terms(model: ModalModel, impacts: Sequence[Impact], *, sample_rate_hz: int = 44_100,
                duration_s: float | None = None, quantity: str = "acceleration", pickup: Pickup | None = None,
                mode_transfer: np.ndarray | None = None) -> ModalTerms:
    """The :class:`ModalTerms` of ``impacts`` on ``model`` (arguments as :func:`synthesize_impacts`)."""
    s, times, amplitudes, n_samples, _, (coeffs, starts, taus) = _prepare(
        model, impacts, sample_rate_hz, duration_s, quantity, pickup, mode_transfer
    )
    return ModalTerms(poles=s, times_s=times, amplitudes=amplitudes, pulse_coeffs=coeffs, pulse_starts_s=starts,
                      pulse_durations_s=taus, order=_QUANTITIES[quantity], n_samples=n_samples,
                      sample_rate_hz=int(sample_rate_hz))


def synthesize_impacts(
    model: ModalModel,
    impacts: Sequence[Impact],
    *,
    sample_rate_hz: int = 44_100,
    duration_s: float | None = None,
    quantity: str = "acceleration",
    pickup: Pickup | None = None,
    mode_transfer: np.ndarray | None = None,
    block_size: int = 512,
) -> AudioClip:
    """Synthesize the sound of ``impacts`` on ``model``.

    Parameters
    ----------
    model : ModalModel
    impacts : sequence of Impact
    sample_rate_hz : int > 0, default=44100
    duration_s : float > 0, optional
        Default: :func:`default_duration_s` (until the slowest mode fell by 60 dB, at most 10 s).
    quantity : {'displacement', 'velocity', 'acceleration'}, default='acceleration'
    pickup : Pickup, optional
        Where the output is measured; default the first impact's point and direction.
    mode_transfer : ndarray of shape (n_modes,) or (n_impacts, n_modes), optional
        Per-mode (complex) transfer replacing the pickup, e.g. acoustic pressure per unit modal
        displacement; one row per impact when the listener sees each impact differently (a moving object).
    block_size : int, default=512
        Samples per block of the vectorized recursion (speed only; results agree to rounding).

    Returns
    -------
    AudioClip
        float32 samples, not normalized (units of ``quantity`` times those of the transfer).

    Raises
    ------
    AudioError
        For invalid arguments, and when a sample would not fit float32 (never Inf in the output).
    """
    terms = modal_terms(model, impacts, sample_rate_hz=sample_rate_hz, duration_s=duration_s, quantity=quantity,
                        pickup=pickup, mode_transfer=mode_transfer)
    return AudioClip(synthesize_terms(terms, block_size=block_size), sample_rate_hz, terms.n_modes, quantity)


def synthesize_terms(terms: ModalTerms, *, block_size: int = 512) -> np.ndarray:
    """The float32 samples of :class:`ModalTerms` (what :func:`synthesize_impacts` returns).

    Raises
    ------
    AudioError
        When a sample would not fit float32.
    """
    s, times, amplitudes, n_samples, n_modes = (terms.poles, terms.times_s, terms.amplitudes, terms.n_samples,
                                                terms.n_modes)
    sample_rate_hz = terms.sample_rate_hz
    pulses = (terms.pulse_coeffs, terms.pulse_starts_s, terms.pulse_durations_s)
    out = np.zeros(n_samples, dtype=np.float64)
    if n_modes == 0 or len(times) == 0 or n_samples == 0:
        return out.astype(np.float32)
    block = int(block_size)
    n_blocks = -(-n_samples // block)
    step = s / sample_rate_hz
    powers = np.exp(np.arange(block)[:, None] * step[None, :])  # (block, modes)
    z_block = np.exp(block * step)

    first = np.ceil(times * sample_rate_hz - 1e-9).astype(np.int64)  # first sample at or after t_k
    valid = first < n_samples
    first, amplitudes = first[valid], amplitudes[valid]
    frac = first - times[valid] * sample_rate_hz  # in [0, 1): sub-sample timing folded into the phase
    amplitudes = amplitudes * np.exp(frac[:, None] * step[None, :])
    block_of = first // block
    offset = first - block_of * block

    # partial responses inside each impact's own block
    partial = (powers @ amplitudes.T).imag  # (block, impacts): response m samples after the impact
    m = np.arange(block)[:, None]
    inside = m < (block - offset)[None, :]
    target = first[None, :] + m
    inside &= target < n_samples
    np.add.at(out, target[inside], partial[inside])

    # state injections at the start of the following block, then the block recursion
    injections = np.zeros((n_blocks + 1, n_modes), dtype=np.complex128)
    np.add.at(injections, block_of + 1, amplitudes * np.exp((block - offset)[:, None] * step[None, :]))
    states = np.empty((n_blocks, n_modes), dtype=np.complex128)
    state = np.zeros(n_modes, dtype=np.complex128)
    for b in range(n_blocks):
        state = state * z_block + injections[b]
        states[b] = state
    # Im(P @ S) as one real matrix product
    real_powers = np.concatenate([powers.imag, powers.real], axis=1)  # (block, 2 modes)
    real_states = np.concatenate([states.real, states.imag], axis=1).T  # (2 modes, blocks)
    body = (real_powers @ real_states).T.reshape(-1)[:n_samples]
    out += body
    # while each contact lasts: the exact forced response
    index, values = _pulse_response(s, *pulses, sample_rate_hz, n_samples, terms.order, powers)
    np.add.at(out, index, values)
    return _as_float32(out)


def synthesize_impacts_naive(
    model: ModalModel,
    impacts: Sequence[Impact],
    *,
    sample_rate_hz: int = 44_100,
    duration_s: float | None = None,
    quantity: str = "acceleration",
    pickup: Pickup | None = None,
    mode_transfer: np.ndarray | None = None,
) -> AudioClip:
    """Reference implementation: a Python loop per impact and per mode (for tests and benchmarks)."""
    s, times, amplitudes, n_samples, n_modes, (coeffs, starts, taus) = _prepare(
        model, impacts, sample_rate_hz, duration_s, quantity, pickup, mode_transfer
    )
    out = np.zeros(n_samples, dtype=np.float64)
    t = np.arange(n_samples) / sample_rate_hz
    p = _QUANTITIES[quantity]
    for k in range(len(times)):
        # during the pulse: G(u) = int_0^u f(v) e^{s (u - v)} dv, f(v) = (a/2) sin(a v), in closed form
        if taus[k] > 0 and n_modes:
            first = int(np.ceil(starts[k] * sample_rate_hz - 1e-9))
            end = min(int(np.ceil(times[k] * sample_rate_hz - 1e-9)), n_samples)
            if first < end:
                u = t[first:end] - starts[k]
                a = np.pi / taus[k]
                force, force_rate = 0.5 * a * np.sin(a * u), 0.5 * a**2 * np.cos(a * u)
                for i in range(n_modes):
                    si = s[i] * (1.0 + 1e-7) if min(abs(1j * a - s[i]), abs(1j * a + s[i])) < 1e-7 * a else s[i]
                    g = a / 4j * ((np.exp(1j * a * u) - np.exp(si * u)) / (1j * a - si)
                                  - (np.exp(-1j * a * u) - np.exp(si * u)) / (-1j * a - si))
                    value = [g, force + s[i] * g, force_rate + s[i] * force + s[i] ** 2 * g][p]
                    out[first:end] += (coeffs[k, i] * value).imag
        start = int(np.ceil(times[k] * sample_rate_hz - 1e-9))
        if start >= n_samples:
            continue
        dt = t[start:] - times[k]
        for i in range(n_modes):
            out[start:] += (amplitudes[k, i] * np.exp(s[i] * dt)).imag
    return AudioClip(_as_float32(out), sample_rate_hz, n_modes, quantity)


def normalize_peak(samples: np.ndarray, *, peak: float = 0.9) -> tuple[np.ndarray, float]:
    """Scale so that ``max |x| = peak``; returns (scaled float32 samples, gain). Silence stays silent."""
    x = np.asarray(samples, dtype=np.float64)
    top = float(np.max(np.abs(x))) if x.size else 0.0
    if not math.isfinite(top):
        raise AudioError("samples contain NaN or Inf")
    gain = peak / top if top > 0 else 1.0
    return (x * gain).astype(np.float32), gain


def write_wav(path: str | Path, samples: np.ndarray, sample_rate_hz: int, *, subtype: str = "FLOAT") -> Path:
    """Write mono ``samples`` to a WAV file with soundfile, through a temporary name and a rename."""
    import soundfile

    x = np.asarray(samples)
    if x.ndim != 1:
        raise AudioError(f"samples must be mono, shape (n,); got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise AudioError("refusing to write audio that contains NaN or Inf")
    path = Path(path)
    with atomic_write(path, ".wav") as tmp, soundfile.SoundFile(tmp, "w", samplerate=int(sample_rate_hz), channels=1,
                                                                 subtype=subtype, format="WAV") as handle:
        # libsndfile adds a PEAK chunk with a wall-clock timestamp to float WAVs: drop it, so
        # the same audio always gives the same bytes
        soundfile._snd.sf_command(handle._file, _SFC_SET_ADD_PEAK_CHUNK, soundfile._ffi.NULL, 0)
        handle.write(x)
    return path
