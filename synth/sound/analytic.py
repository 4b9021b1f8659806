"""Analytic references for checking the FEM modal engine (:mod:`synth.sound.modal`).

Closed forms and Rayleigh–Ritz references for three free bodies, plus mode-shape classifiers
that tell FEM modes of different kinds apart:

* a free-free bar: Euler–Bernoulli (``cos βL cosh βL = 1``) and Timoshenko (shear and rotary
  inertia, Cowper's shear coefficient; Rayleigh–Ritz with Legendre polynomials);
* a completely free square plate: Kirchhoff (thin) and Mindlin (thick, κ = π²/12) plate theory,
  both by Rayleigh–Ritz over Legendre products (the Kirchhoff values reproduce Leissa's table,
  :data:`LEISSA_FREE_SQUARE_NU03`);
* Lamb's (1882) free elastic sphere: the exact spheroidal (S_n) and torsional (T_n) frequency
  equations, each root a multiplet of 2n + 1 modes;
* mode-shape classification: bending / lateral / torsional / axial fractions of a bar's modes
  (:func:`classify_bar_modes`), the radial energy fraction of a sphere's modes and the
  out-of-plane fraction of a plate's.

numpy and scipy only; ``experiments/validation.py`` runs the FEM against these.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = [
    "EULER_BERNOULLI_RATIOS",
    "LEISSA_FREE_SQUARE_NU03",
    "free_free_beta_l",
    "euler_bernoulli_free_free_hz",
    "cowper_shear_coefficient",
    "timoshenko_free_free_hz",
    "kirchhoff_plate_lambda2",
    "mindlin_plate_lambda2",
    "lamb_sphere_spheroidal",
    "lamb_sphere_torsional",
    "lamb_sphere_multiplets",
    "classify_bar_modes",
]

#: Euler–Bernoulli free-free bar: ratios of the first bending modes (β_n L)² / (β_1 L)².
EULER_BERNOULLI_RATIOS = (1.0, 2.7565, 5.4039, 8.9330)
#: Leissa, *Vibration of Plates* (NASA SP-160, 1969), completely free square plate, ν = 0.3:
#: λ² = ω a² √(ρh/D) of the first flexural modes (the fourth is a degenerate pair).
LEISSA_FREE_SQUARE_NU03 = (13.468, 19.596, 24.270, 34.801, 34.801)


# ============================================================================================ analytic references

def free_free_beta_l(n: int) -> np.ndarray:
    """The first ``n`` positive roots of ``cos x cosh x = 1`` (free-free Euler–Bernoulli beam, β_n L).

    Solved as ``cos x - 1 / cosh x = 0`` (bounded) by Brent's method around ``(k + 1/2) π``.
    """
    from scipy.optimize import brentq

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1; got {n!r}")
    f = lambda x: math.cos(x) - 1.0 / math.cosh(x)  # noqa: E731
    return np.array([brentq(f, (k + 0.5) * math.pi - 0.4, (k + 0.5) * math.pi + 0.4, xtol=1e-14)
                     for k in range(1, n + 1)])


def euler_bernoulli_free_free_hz(youngs_modulus_pa: float, density_kg_m3: float, length_m: float,
                                 thickness_m: float, n: int = 3) -> np.ndarray:
    """Bending frequencies (Hz) of a free-free rectangular bar vibrating across ``thickness_m``:
    ``ω_n = (β_n L)² sqrt(E I / (ρ A L⁴))`` with ``I / A = t² / 12``."""
    beta_l = free_free_beta_l(n)
    return beta_l**2 / (2 * math.pi * length_m**2) * math.sqrt(youngs_modulus_pa * thickness_m**2 / 12.0 / density_kg_m3)


def cowper_shear_coefficient(poisson_ratio: float) -> float:
    """Timoshenko shear coefficient of a rectangular section, ``κ = 10 (1 + ν) / (12 + 11 ν)``
    (Cowper, J. Appl. Mech. 33, 335, 1966)."""
    return 10.0 * (1.0 + poisson_ratio) / (12.0 + 11.0 * poisson_ratio)


def _legendre_matrices(n_terms: int, half_length: float) -> dict[str, np.ndarray]:
    """``S_pq[i, k] = ∫ P_i^(p)(x/b) P_k^(q)(x/b) dx`` over ``[-b, b]`` (Legendre P_0..P_{N-1}), exact Gauss quadrature."""
    from numpy.polynomial import legendre

    x, w = legendre.leggauss(n_terms + 4)
    values = np.zeros((3, n_terms, len(x)))
    for i in range(n_terms):
        c = np.zeros(n_terms)
        c[i] = 1.0
        for p in range(3):
            values[p, i] = legendre.legval(x, legendre.legder(c, p) if p else c)
    b = float(half_length)
    out = {}
    for p in range(3):
        for q in range(3):
            out[f"{p}{q}"] = (values[p] * w) @ values[q].T * b ** (1 - p - q)
    return out


def timoshenko_free_free_hz(youngs_modulus_pa: float, poisson_ratio: float, density_kg_m3: float, length_m: float,
                            thickness_m: float, n: int = 3, *, shear_coefficient: float | None = None,
                            n_terms: int = 40, shear_modulus_pa: float | None = None) -> np.ndarray:
    """Bending frequencies (Hz) of a free-free Timoshenko beam (rectangular section, bending across ``thickness_m``).

    Rayleigh–Ritz with Legendre polynomials (``n_terms`` each) for the deflection w and the section
    rotation ψ: ``U = ½∫ E I ψ'² + κ G A (w' − ψ)²``, ``T = ½ω² ∫ ρ A w² + ρ I ψ²``; the free ends are
    natural boundary conditions and the two rigid modes are dropped.  The values are upper bounds
    converging from above (5+ digits at 40 terms for the first modes of slender bars).
    ``shear_modulus_pa`` overrides ``E / (2 (1 + ν))`` (a very large value gives Euler–Bernoulli
    without rotary inertia only if the rotary inertia is also negligible).
    """
    import scipy.linalg

    kappa = cowper_shear_coefficient(poisson_ratio) if shear_coefficient is None else float(shear_coefficient)
    g = youngs_modulus_pa / (2 * (1 + poisson_ratio)) if shear_modulus_pa is None else float(shear_modulus_pa)
    area, inertia = thickness_m, thickness_m**3 / 12.0  # per unit width
    s = _legendre_matrices(n_terms, length_m / 2)
    shear, bend = kappa * g * area, youngs_modulus_pa * inertia
    k = np.block([[shear * s["11"], -shear * s["10"]], [-shear * s["10"].T, bend * s["11"] + shear * s["00"]]])
    m = np.block([[density_kg_m3 * area * s["00"], np.zeros_like(s["00"])],
                  [np.zeros_like(s["00"]), density_kg_m3 * inertia * s["00"]]])
    values = scipy.linalg.eigh(k, m, eigvals_only=True, subset_by_index=[0, n + 1])
    return np.sqrt(np.maximum(values[2:2 + n], 0.0)) / (2 * math.pi)


def kirchhoff_plate_lambda2(poisson_ratio: float, n: int = 5, *, n_terms: int = 16) -> np.ndarray:
    """First ``n`` flexural frequency parameters ``λ² = ω a² √(ρh/D)`` of a completely free square
    Kirchhoff plate of side a (the three rigid modes dropped).

    Rayleigh–Ritz over products ``P_i(x) P_j(y)`` of Legendre polynomials (complete polynomials:
    upper bounds that converge from above; 16 terms per direction give 5 digits for the first ten
    modes).  Energy ``U = D/2 ∫ w_xx² + w_yy² + 2ν w_xx w_yy + 2(1 − ν) w_xy²``, kinetic ``ρh ω²/2 ∫ w²``.
    At ν = 0.3 it reproduces :data:`LEISSA_FREE_SQUARE_NU03` (Leissa 1969, NASA SP-160).
    """
    import scipy.linalg

    s = _legendre_matrices(n_terms, 1.0)  # side a = 2
    kr = np.kron
    k = (kr(s["22"], s["00"]) + kr(s["00"], s["22"]) + poisson_ratio * (kr(s["20"], s["02"]) + kr(s["02"], s["20"]))
         + 2 * (1 - poisson_ratio) * kr(s["11"], s["11"]))
    m = kr(s["00"], s["00"])
    values = scipy.linalg.eigh(k, m, eigvals_only=True, subset_by_index=[0, n + 2])
    return 4.0 * np.sqrt(np.maximum(values[3:3 + n], 0.0))  # λ² = ω a² sqrt(ρh/D), a = 2


def mindlin_plate_lambda2(poisson_ratio: float, thickness_ratio: float, n: int = 5, *, n_terms: int = 16,
                          shear_coefficient: float = math.pi**2 / 12) -> np.ndarray:
    """As :func:`kirchhoff_plate_lambda2` for a Mindlin plate of thickness ``h = thickness_ratio · a``.

    Deflection w and rotations ψx, ψy each expanded in Legendre products; bending energy
    ``D/2 ∫ ψx,x² + ψy,y² + 2ν ψx,x ψy,y + (1 − ν)/2 (ψx,y + ψy,x)²``, transverse shear
    ``κ G h / 2 ∫ (w,x + ψx)² + (w,y + ψy)²`` with Mindlin's κ = π²/12 (Mindlin, J. Appl. Mech. 18,
    31, 1951), kinetic ``ω²/2 ∫ ρh w² + ρh³/12 (ψx² + ψy²)``.  Tends to Kirchhoff as h/a → 0 and
    is lower for thick plates.  Frequencies are reported as Kirchhoff's parameter λ² = ω a² √(ρh/D).
    """
    import scipy.linalg

    nu, a = float(poisson_ratio), 2.0
    h = float(thickness_ratio) * a
    s = _legendre_matrices(n_terms, a / 2)
    kr = np.kron
    d = h**3 / (12 * (1 - nu**2))  # E = 1, ρ = 1
    kgh = shear_coefficient * h / (2 * (1 + nu))
    zero = np.zeros_like(kr(s["00"], s["00"]))
    kww = kgh * (kr(s["11"], s["00"]) + kr(s["00"], s["11"]))
    kwx = kgh * kr(s["10"], s["00"])
    kwy = kgh * kr(s["00"], s["10"])
    kxx = d * (kr(s["11"], s["00"]) + (1 - nu) / 2 * kr(s["00"], s["11"])) + kgh * kr(s["00"], s["00"])
    kyy = d * (kr(s["00"], s["11"]) + (1 - nu) / 2 * kr(s["11"], s["00"])) + kgh * kr(s["00"], s["00"])
    kxy = d * (nu * kr(s["10"], s["01"]) + (1 - nu) / 2 * kr(s["01"], s["10"]))
    k = np.block([[kww, kwx, kwy], [kwx.T, kxx, kxy], [kwy.T, kxy.T, kyy]])
    m00 = kr(s["00"], s["00"])
    m = np.block([[h * m00, zero, zero], [zero, h**3 / 12 * m00, zero], [zero, zero, h**3 / 12 * m00]])
    values = scipy.linalg.eigh(k, m, eigvals_only=True, subset_by_index=[0, n + 2])
    omega = np.sqrt(np.maximum(values[3:3 + n], 0.0))
    return omega * a**2 * math.sqrt(h / d)


def _spherical_jn_derivatives(n: int, x):
    from scipy.special import spherical_jn

    j, jp = spherical_jn(n, x), spherical_jn(n, x, derivative=True)
    jpp = -2.0 / x * jp - (1.0 - n * (n + 1) / x**2) * j  # the spherical Bessel equation
    return j, jp, jpp


def _sound_speed_ratio(poisson_ratio: float) -> float:
    """c_L / c_T = sqrt(2 (1 − ν) / (1 − 2ν))."""
    return math.sqrt(2 * (1 - poisson_ratio) / (1 - 2 * poisson_ratio))


def _spheroidal_determinant(n: int, eta: float, poisson_ratio: float) -> float:
    """Traction-free determinant of a sphere (radius 1) for u = ∇φ + ∇×∇×(r χ), φ = j_n(hr) Y_n, χ = j_n(kr) Y_n.

    With f = j_n(hr), g = j_n(kr): u_r = U Y, u_tangential = V ∇_1 Y, U = f' + n(n+1) g / r,
    V = f / r + (r g)' / r; σ_rr = −λ h² f + 2μ U' and σ_rθ ∝ U / r + V' − V / r vanish at r = 1.
    """
    ratio = _sound_speed_ratio(poisson_ratio)
    lam_over_mu = 2 * poisson_ratio / (1 - 2 * poisson_ratio)
    k, h = eta, eta / ratio
    fj, fjp, fjpp = _spherical_jn_derivatives(n, h)
    gj, gjp, gjpp = _spherical_jn_derivatives(n, k)
    f, fp, fpp = fj, h * fjp, h * h * fjpp
    g, gp, gpp = gj, k * gjp, k * k * gjpp
    ll = n * (n + 1)
    if n == 0:  # radial (breathing) modes: σ_rr only
        return -lam_over_mu * h * h * f + 2 * fpp
    r1a, r1b = -lam_over_mu * h * h * f + 2 * fpp, 2 * ll * (gp - g)
    r2a, r2b = 2 * fp - 2 * f, ll * g + gpp - 2 * g
    return r1a * r2b - r1b * r2a


def _roots(function: Callable[[np.ndarray], np.ndarray], count: int, *, start: float = 0.05, step: float = 0.005,
           stop: float = 60.0, chunk: int = 400) -> list[float]:
    """The first ``count`` roots above ``start`` of a vectorized ``function``: sign changes on a grid, then Brent."""
    from scipy.optimize import brentq

    roots: list[float] = []
    lo = start
    while len(roots) < count and lo < stop:
        xs = lo + step * np.arange(chunk + 1)
        values = np.asarray(function(xs), dtype=np.float64)
        for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0):
            roots.append(brentq(lambda x: float(function(np.array([x]))[0]), xs[i], xs[i + 1], xtol=1e-13))
        lo = float(xs[-1])
    if len(roots) < count:
        raise RuntimeError(f"found {len(roots)} of {count} roots below {stop}")
    return roots[:count]


def lamb_sphere_spheroidal(n: int, poisson_ratio: float, count: int = 1) -> np.ndarray:
    """The first ``count`` spheroidal frequencies ``η = ω a / c_T`` of angular degree n of a free elastic sphere.

    Lamb, "On the vibrations of an elastic sphere", Proc. London Math. Soc. 13, 189 (1882); the
    frequency equation is the vanishing of the 2×2 traction determinant (radial and tangential
    stress at r = a) of the potentials ``j_n(ω r / c_L) Y_n`` and ``j_n(ω r / c_T) Y_n`` (one row for
    n = 0, the breathing modes); roots by a scan in η and Brent's method.  Independently of this
    derivation the tests check it against the form of Sato & Usami (1962), Lamb's breathing mode
    (ω a / c_L = 0.816 π at ν = 1/4) and the n = 2 value η = 2.640 at ν = 1/4.  n = 1 starts above the
    rigid translation (η = 0).
    """
    if not (isinstance(n, (int, np.integer)) and n >= 0):
        raise ValueError(f"n must be an integer >= 0; got {n!r}")
    return np.array(_roots(lambda eta: _spheroidal_determinant(int(n), eta, poisson_ratio), count))


def lamb_sphere_torsional(n: int, count: int = 1) -> np.ndarray:
    """The first ``count`` torsional frequencies ``η = ω a / c_T`` of degree n >= 1 of a free elastic sphere.

    Lamb (1882): a traction-free surface for u = ∇×(r j_n(kr) Y_n) means
    ``(n − 1) j_n(η) = η j_{n+1}(η)`` (independent of ν); n = 1 starts above the rigid rotation.
    """
    from scipy.special import spherical_jn

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"torsional modes need n >= 1; got {n!r}")
    return np.array(_roots(lambda eta: (n - 1) * spherical_jn(n, eta) - eta * spherical_jn(n + 1, eta), count))


def lamb_sphere_multiplets(poisson_ratio: float, n_multiplets: int, *, max_degree: int = 8) -> list[dict]:
    """The lowest ``n_multiplets`` multiplets of a free sphere: ``{label, kind ('S'/'T'), n, overtone, eta, multiplicity}``."""
    found = []
    for n in range(0, max_degree + 1):
        for overtone, eta in enumerate(lamb_sphere_spheroidal(n, poisson_ratio, 3)):
            found.append({"label": f"S{n}" + (f" #{overtone + 1}" if overtone else ""), "kind": "S", "n": n,
                          "overtone": overtone, "eta": float(eta), "multiplicity": 2 * n + 1})
        if n >= 1:
            for overtone, eta in enumerate(lamb_sphere_torsional(n, 3)):
                found.append({"label": f"T{n}" + (f" #{overtone + 1}" if overtone else ""), "kind": "T", "n": n,
                              "overtone": overtone, "eta": float(eta), "multiplicity": 2 * n + 1})
    found.sort(key=lambda m: m["eta"])
    chosen = found[:n_multiplets]
    # every multiplet below the highest chosen one must have a degree <= max_degree
    lowest_beyond = min(lamb_sphere_spheroidal(max_degree + 1, poisson_ratio, 1)[0],
                        lamb_sphere_torsional(max_degree + 1, 1)[0])
    if chosen[-1]["eta"] >= lowest_beyond:
        raise ValueError(f"n_multiplets={n_multiplets} reaches beyond degree {max_degree}; raise max_degree")
    return chosen


# ============================================================================================ mode classification

def _energies(shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = shapes.reshape(-1, 3, shapes.shape[1])  # (n_vertices, 3, n_modes)
    return u, np.sum(u**2, axis=(0, 1))


def classify_bar_modes(vertices: np.ndarray, shapes: np.ndarray, *, n_slices: int = 24) -> tuple[list[str], np.ndarray]:
    """Type of each mode of a bar along x (width y, thickness z), from its nodal displacements.

    Nodes are binned into ``n_slices`` slices along x; per slice, the mean displacements
    (cross-section translation) and the mean rotation about x are fitted.  Energy fractions of
    coherent z translation ('B': bending across the thickness), y translation ('L': lateral
    bending), rotation ('T': torsion) and x translation ('A': axial) are returned with the label of
    the largest ('?' if it is below 0.5).  Returns ``(labels, fractions of shape (n_modes, 4))``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2
    u, total = _energies(np.asarray(shapes, dtype=np.float64))
    edges = np.linspace(v[:, 0].min(), v[:, 0].max() + 1e-12, n_slices + 1)
    slot = np.clip(np.searchsorted(edges, v[:, 0], side="right") - 1, 0, n_slices - 1)
    fractions = np.zeros((u.shape[2], 4))
    for s in range(n_slices):
        sel = slot == s
        if not np.any(sel):
            continue
        y, z = v[sel, 1] - v[sel, 1].mean(), v[sel, 2] - v[sel, 2].mean()
        us = u[sel]  # (k, 3, n_modes)
        count = sel.sum()
        mean = us.mean(axis=0)  # (3, n_modes)
        fractions[:, 0] += count * mean[2] ** 2
        fractions[:, 1] += count * mean[1] ** 2
        fractions[:, 3] += count * mean[0] ** 2
        r2 = np.sum(y**2 + z**2)
        if r2 > 0:
            theta = (y @ us[:, 2, :] - z @ us[:, 1, :]) / r2
            fractions[:, 2] += theta**2 * r2
    fractions /= np.maximum(total, 1e-300)[:, None]
    labels = ["BLTA"[int(np.argmax(f))] if f.max() >= 0.5 else "?" for f in fractions]
    return labels, fractions


def _radial_fraction(vertices: np.ndarray, shapes: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    v = v - (v.min(axis=0) + v.max(axis=0)) / 2
    r = np.linalg.norm(v, axis=1)
    keep = r > 1e-9 * r.max()
    u, total = _energies(shapes)
    radial = np.einsum("vc,vcm->vm", v[keep] / r[keep, None], u[keep])
    return np.sum(radial**2, axis=0) / np.maximum(total, 1e-300)


def _out_of_plane_fraction(shapes: np.ndarray) -> np.ndarray:
    u, total = _energies(shapes)
    return np.sum(u[:, 2, :] ** 2, axis=0) / np.maximum(total, 1e-300)
