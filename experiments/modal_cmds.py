"""``audible-shapes materials | modes | strike``: the modal sound engine from the command line."""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from synth.sound.audio import Impact, default_duration_s, normalize_peak, synthesize_impacts, write_wav
from synth.materials import decay_time_s, get_material, load_materials
from synth.geometry.meshio import BUILTIN_SOLIDS
from synth.geometry.tetmesh import BACKENDS, tetrahedralize
from synth.presets import load_preset
from synth.sound.modal import modal_model

#: The knobs' defaults are the `default` preset's, as for every dataset.
_DEFAULT = load_preset("default")

__all__ = ["register", "default_strike_point"]


def _vector(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z; got {text!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z; got {text!r}")
    return values  # type: ignore[return-value]


def _positive(text: str) -> float:
    value = float(text)
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number; got {text!r}")
    return value


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mesh", help=f"a mesh file (OBJ, STL, PLY, OFF, GLB, ...) or a bundled solid: {', '.join(BUILTIN_SOLIDS)}")
    parser.add_argument("--material", required=True, help="material name (see `audible-shapes materials`)")
    parser.add_argument("--size", type=_positive, default=None, metavar="METRES",
                        help="bounding-box diagonal in metres (default: the mesh as it is, in metres)")
    parser.add_argument("--resolution", type=_positive, default=_DEFAULT.tet_resolution,
                        help=f"tet edge length / bbox diagonal (default {_DEFAULT.tet_resolution}, the default preset's)")
    parser.add_argument("--order", type=int, choices=(1, 2), default=_DEFAULT.tet_order,
                        help=f"tet order: 1 linear (4-node), 2 quadratic (10-node, curved on smooth surfaces; about as "
                             f"accurate on a much coarser mesh) (default {_DEFAULT.tet_order}, the default preset's)")
    parser.add_argument("--backend", choices=BACKENDS, default=_DEFAULT.tet_backend,
                        help=f"tetrahedralization backend (default {_DEFAULT.tet_backend})")
    parser.add_argument("--max-freq", type=_positive, default=None, metavar="HZ",
                        help="highest mode kept (default min(20 kHz, Nyquist))")
    parser.add_argument("--mode-budget", type=int, default=_DEFAULT.mode_budget,
                        help=f"at most this many modes (default {_DEFAULT.mode_budget}, the default preset's)")


def _model_from_args(args, sample_rate_hz: float = float(_DEFAULT.sample_rate_hz)):
    material = get_material(args.material)
    t0 = time.perf_counter()
    mesh = tetrahedralize(args.mesh, backend=args.backend, resolution=args.resolution)
    t1 = time.perf_counter()
    _log(f"tet mesh: {mesh.n_vertices} vertices, {mesh.n_tets} tets ({t1 - t0:.2f} s, {args.backend})")
    model = modal_model(mesh, material, size_m=args.size, max_freq_hz=args.max_freq,
                        mode_budget=args.mode_budget, sample_rate_hz=sample_rate_hz, order=args.order)
    _log(f"modal model: {model.n_modes} modes in {model.band_hz[0]:g}-{model.band_hz[1]:g} Hz, "
         f"{'quadratic' if model.tet_order == 2 else 'linear'} tets, {model.mode_shapes.shape[0]} DOFs "
         f"({time.perf_counter() - t1:.2f} s)")
    return mesh, model


def _cmd_materials(args) -> int:
    table = load_materials()
    if args.json:
        print(json.dumps({name: {k: v for k, v in vars(m).items()} for name, m in table.items()}, indent=2))
        return 0
    header = f"{'name':<14}{'E (Pa)':>10}{'nu':>7}{'rho':>7}{'mu':>6}{'e':>6}{'alpha (s)':>11}{'beta (1/s)':>11}{'T60@1kHz':>10}  {'damping':<12}sound20k"
    print(header)
    print("-" * len(header))
    for name, m in table.items():
        t60 = float(decay_time_s(m, 1000.0))
        print(f"{name:<14}{m.youngs_modulus_pa:>10.3g}{m.poisson_ratio:>7.3g}{m.density_kg_m3:>7.0f}{m.friction:>6.2f}"
              f"{m.restitution:>6.2f}{m.damping_stiffness_s:>11.2g}{m.damping_mass_per_s:>11.3g}{t60:>9.3f}s  "
              f"{m.damping_model:<12}{'yes' if m.sound20k else ''}")
    print("\nDamping: rayleigh C = alpha K + beta M, zeta = (alpha w + beta / w) / 2; loss_factor zeta = eta / 2; "
          "power_law zeta = zeta_1k (f / 1 kHz)^b; sources and each material's reason in configs/materials.yaml")
    return 0


def _cmd_modes(args) -> int:
    mesh, model = _model_from_args(args)
    if args.json:
        out = model.summary()
        out.update(n_vertices=mesh.n_vertices, n_tets=mesh.n_tets, n_nodes=int(model.vertices.shape[0]))
        print(json.dumps(out))
        return 0
    print(f"{model.n_modes} modes of {args.mesh} in {model.material.name}, size {model.size_m:.4g} m, "
          f"{'quadratic' if model.tet_order == 2 else 'linear'} tets "
          f"({model.rigid_modes_dropped} rigid modes dropped, {model.overdamped_dropped} overdamped dropped)")
    print(f"{'#':>4}{'frequency (Hz)':>16}{'damping ratio':>15}{'T60 (s)':>10}")
    t60 = 3.0 * np.log(10.0) / model.decay_rates_per_s
    for i, (f, z, t) in enumerate(zip(model.frequencies_hz, model.damping_ratios, t60)):
        print(f"{i:>4}{f:>16.2f}{z:>15.3e}{t:>10.3f}")
    return 0


def default_strike_point(vertices: np.ndarray) -> tuple[float, float, float]:
    """Above the top face, off the symmetry planes (so that most modes are excited); projected onto the surface."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre, extent = (lo + hi) / 2, hi - lo
    return tuple(centre + np.array([0.18, 0.11, 0.75]) * extent)  # type: ignore[return-value]


def _cmd_strike(args) -> int:
    _, model = _model_from_args(args, sample_rate_hz=float(args.sample_rate))
    if args.vertex is not None:
        impact = Impact(time_s=0.0, impulse_ns=args.impulse, direction=args.direction, vertex=args.vertex,
                        contact_duration_s=args.contact_duration)
    else:
        point = args.at if args.at is not None else default_strike_point(model.corner_vertices)
        impact = Impact(time_s=0.0, impulse_ns=args.impulse, direction=args.direction, point=point,
                        contact_duration_s=args.contact_duration)
    duration = args.duration if args.duration is not None else min(default_duration_s(model, [impact]), 8.0)
    clip = synthesize_impacts(model, [impact], sample_rate_hz=int(args.sample_rate), duration_s=duration)
    samples = clip.samples
    gain = 1.0
    if args.normalize == "peak":
        samples, gain = normalize_peak(samples)
    write_wav(args.output, samples, clip.sample_rate_hz)
    _log(f"wrote {args.output}: {clip.duration_s:.2f} s at {clip.sample_rate_hz} Hz, {clip.n_modes_synthesized} modes"
         + (f", peak-normalized (gain {gain:.3g} per m/s^2)" if args.normalize == "peak" else ", in m/s^2"))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("materials", help="list the material table")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=_cmd_materials)

    p = subparsers.add_parser("modes", help="vibration modes of a mesh in a material")
    _add_model_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_modes)

    p = subparsers.add_parser("strike", help="strike a mesh and write the sound as a WAV file")
    _add_model_arguments(p)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--vertex", type=int, default=None, help="tet-mesh node to strike")
    where.add_argument("--at", type=_vector, default=None, metavar="X,Y,Z",
                       help="point to strike (metres, projected onto the surface); default: near the top, off-centre")
    p.add_argument("--direction", type=_vector, default=None, metavar="X,Y,Z",
                   help="force direction (default: into the surface)")
    p.add_argument("--impulse", type=_positive, default=1e-3, metavar="NS", help="impulse in N s (default 1e-3)")
    p.add_argument("--contact-duration", type=float, default=1e-4, metavar="S",
                   help="half-sine contact duration in s (default 1e-4; 0 = ideal impulse)")
    p.add_argument("--duration", type=_positive, default=None, metavar="S",
                   help="clip length in s (default: until a 60 dB decay, at most 8 s)")
    p.add_argument("--sample-rate", type=int, default=_DEFAULT.sample_rate_hz, metavar="HZ",
                   help=f"sample rate (default {_DEFAULT.sample_rate_hz}, the default preset's)")
    p.add_argument("--normalize", choices=("peak", "none"), default="peak",
                   help="peak: scale to 0.9 full scale (default); none: write m/s^2 as float")
    p.add_argument("-o", "--output", required=True, help="output WAV path")
    p.set_defaults(func=_cmd_strike)
