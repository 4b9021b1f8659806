"""``audible-shapes calibrate``: fit a material's E/rho and damping to a recording of a struck object (Sec. 4).

    audible-shapes calibrate RECORDING --mesh MESH --material NAME [--size M] [--start-s S] [--end-s S]
        [--max-partials N] [--min-spacing R] [--min-freq HZ] [--max-freq HZ] [-o DIR] [--json]

The method is :mod:`synth.sound.calibration`.  Writes ``DIR/calibration.md`` (the fitted values, the per-partial
table and every damping model's residual), ``DIR/calibration.json`` and ``DIR/calibration.png`` (the
recording's spectrogram, and measured, table and fitted decay rates against frequency, as the paper's Fig. 3c).
"""

from __future__ import annotations

import argparse
import io
import json
import shlex
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from synth.errors import AudioError, ConfigError
from synth.geometry.meshio import BUILTIN_SOLIDS
from synth.geometry.tetmesh import tetrahedralize
from synth.materials import get_material
from synth.presets import load_preset
from synth.sound.calibration import DAMPING_MODELS, calibrate, decay_rates
from synth.sound.modal import modal_model

from .runs import write_run_folder

__all__ = ["register", "read_recording", "format_markdown", "plot_calibration"]

_DEFAULT = load_preset("default")


def read_recording(path: Path, start_s: float | None, end_s: float | None) -> tuple[np.ndarray, int]:
    """Mono float samples of ``path`` (WAV, FLAC, OGG, AIFF: soundfile) between ``start_s`` and ``end_s``."""
    import soundfile

    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    try:
        data, rate = soundfile.read(str(path), dtype="float64", always_2d=True)
    except (soundfile.LibsndfileError, RuntimeError) as exc:
        raise AudioError(f"{path}: not a readable sound file ({exc})") from None
    x = data.mean(axis=1)
    start = int(round((start_s or 0.0) * rate))
    end = len(x) if end_s is None else int(round(end_s * rate))
    if not 0 <= start < end <= len(x) + 1:
        raise ConfigError(f"argument --start-s/--end-s: the segment {start_s}-{end_s} s is outside {path} "
                          f"({len(x) / rate:.3f} s)")
    return x[start:end], int(rate)


def _g(value: float | None, digits: int = 4) -> str:
    return "" if value is None else f"{value:.{digits}g}"


def format_markdown(result: Mapping[str, Any]) -> str:
    fitted, table = result["fitted"], result["table"]
    lines = [
        f"# Calibration of {result['material']} against `{result['recording']}`",
        "",
        f"Mesh `{result['mesh']}` at {result['size_m']:.4g} m; {len(result['partials'])} partials measured, "
        f"{result['matched_partials']} matched to modes (frequency scale {result['frequency_scale']:.4f}).",
        "",
        "| | E/rho (m²/s²) | alpha (s) | beta (1/s) |",
        "|---|---:|---:|---:|",
        f"| table | {table['e_over_rho']:.4g} | {table['damping_stiffness_s']:.3g} | {table['damping_mass_per_s']:.3g} |",
        f"| fitted | {fitted['e_over_rho']:.4g} | {fitted['damping_stiffness_s']:.3g} | {fitted['damping_mass_per_s']:.3g} |",
        "",
        "| Partial | Measured (Hz) | Mode | Table (Hz) | Fitted (Hz) | Measured decay (1/s) | Table decay | Fitted decay "
        "(Rayleigh) | Measured T60 (s) | Fitted T60 (s) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for k, p in enumerate(result["partials"]):
        lines.append(f"| {k + 1} | {p['measured_hz']:.1f} | {p['mode'] if p['mode'] >= 0 else '–'} | {_g(p['table_hz'], 5)} | "
                     f"{_g(p['fitted_hz'], 5)} | {p['measured_decay_per_s']:.3g} | {p['table_decay_per_s']:.3g} | "
                     f"{p['fitted_decay_per_s']:.3g} | {p['measured_t60_s']:.3g} | {p['fitted_t60_s']:.3g} |")
    lines += ["", f"The table's damping model for {result['material']}: {result['table_damping']['model']}. "
              "T60 per partial (s), measured and as each fitted model gives it:", "",
              "| Partial | Measured (Hz) | Measured T60 | Table T60 | " + " | ".join(DAMPING_MODELS) + " |",
              "|---:|---:|---:|---:|" + "---:|" * len(DAMPING_MODELS)]
    for k, p in enumerate(result["partials"]):
        lines.append(f"| {k + 1} | {p['measured_hz']:.1f} | {p['measured_t60_s']:.3g} | {p['table_t60_s']:.3g} | "
                     + " | ".join(f"{p['fitted_t60_s_by_model'][m]:.3g}" for m in DAMPING_MODELS) + " |")
    lines += ["", "Damping models (residual per partial: ln(fitted / measured) decay rate):", "",
              "| Model | Parameters | RMS residual | Per partial |", "|---|---|---:|---|"]
    for name in DAMPING_MODELS:
        m = result["damping_models"][name]
        parameters = ", ".join(f"{k} = {v:.3g}" for k, v in m["parameters"].items())
        per = " ".join(f"{r:+.2f}" for r in m["residuals"])
        best = " (best)" if name == result["best_damping_model"] else ""
        lines.append(f"| {name}{best} | {parameters} | {m['rms_log_residual']:.3f} | {per} |")
    return "\n".join(lines) + "\n"


def plot_calibration(result: Mapping[str, Any], samples: np.ndarray, rate: int) -> bytes:
    """PNG: the recording's spectrogram with the partials marked; decay rate against frequency."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from scipy.signal import spectrogram

    figure = Figure(figsize=(11, 4.2), dpi=110)
    left, right = figure.subplots(1, 2)
    f, t, power = spectrogram(samples, rate, nperseg=1024, noverlap=896)
    db = 10 * np.log10(power + 1e-20)
    left.pcolormesh(t, f / 1000, db, vmin=db.max() - 80, vmax=db.max(), shading="auto", cmap="magma")
    for p in result["partials"]:
        left.axhline(p["measured_hz"] / 1000, color="cyan", lw=0.5, ls=":")
    left.set_ylim(0, min(16, rate / 2000))
    left.set_xlabel("time (s)")
    left.set_ylabel("frequency (kHz)")
    left.set_title(f"{Path(result['recording']).name}", fontsize=9)
    measured_hz = np.array([p["measured_hz"] for p in result["partials"]])
    grid = np.geomspace(max(20.0, measured_hz.min() / 2), min(rate / 2, measured_hz.max() * 2), 200)
    right.scatter(measured_hz, [p["measured_decay_per_s"] for p in result["partials"]], color="black", zorder=3,
                  label="measured")
    table_damping = result["table_damping"]
    right.plot(grid, decay_rates(table_damping["model"], table_damping["parameters"], grid), color="grey", ls="--",
               label=f"table {table_damping['model']} ({result['material']})")
    for name, style in zip(DAMPING_MODELS, ("-", "-.", ":")):
        right.plot(grid, decay_rates(name, result["damping_models"][name]["parameters"], grid), ls=style,
                   label=f"fitted {name} (rms {result['damping_models'][name]['rms_log_residual']:.2f})")
    right.set_xscale("log")
    right.set_yscale("log")
    right.set_xlabel("frequency (Hz)")
    right.set_ylabel("decay rate (1/s); T60 = 6.9 / rate")
    right.legend(fontsize=7)
    right.set_title("decay rates", fontsize=9)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def _cmd_calibrate(args: argparse.Namespace) -> int:
    samples, rate = read_recording(args.recording, args.start_s, args.end_s)
    material = get_material(args.material)
    mesh = tetrahedralize(args.mesh, backend=args.backend, resolution=args.resolution)
    model = modal_model(mesh, material, size_m=args.size, mode_budget=args.mode_budget,
                        sample_rate_hz=float(rate), max_freq_hz=min(20_000.0, rate / 2))
    result = calibrate(samples, rate, model, max_partials=args.max_partials, min_spacing=args.min_spacing,
                       min_freq_hz=args.min_freq, max_freq_hz=args.max_freq)
    result.update(recording=str(args.recording), mesh=str(args.mesh), start_s=args.start_s, end_s=args.end_s)
    if args.output is not None:
        command = "audible-shapes " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
        written = write_run_folder(args.output, markdown=format_markdown(result), result=result, command=command,
                                   files={"calibration.png": plot_calibration(result, samples, rate)},
                                   stem="calibration")
        print(f"wrote {', '.join(p.name for p in written)} to {args.output}", file=sys.stderr)
    print(json.dumps(result, indent=1) if args.json else format_markdown(result), end="" if not args.json else "\n")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` parser to the main CLI."""
    p = subparsers.add_parser(
        "calibrate",
        help="fit a material's E/rho and damping (Rayleigh, loss factor, zeta(f)) to a recording of a struck object",
        description="Measure the recording's partials (frequency and decay rate), match them to the modes of "
                    "MESH in MATERIAL, and fit E/rho and each damping model (synth/sound/calibration.py).",
    )
    p.add_argument("recording", type=Path, metavar="RECORDING", help="a WAV, FLAC, OGG or AIFF file")
    p.add_argument("--mesh", required=True, help=f"a mesh file or a bundled solid: {', '.join(BUILTIN_SOLIDS)}")
    p.add_argument("--material", required=True, help="the material whose table values start the fit")
    p.add_argument("--size", type=float, default=None, metavar="M", help="bounding-box diagonal in metres")
    p.add_argument("--start-s", type=float, default=None, help="start of the strike in the file (s)")
    p.add_argument("--end-s", type=float, default=None, help="end of the part analysed (s)")
    p.add_argument("--max-partials", type=int, default=10, help="at most this many partials (default 10)")
    p.add_argument("--min-spacing", type=float, default=0.0, metavar="R",
                   help="drop a spectral peak within R times its frequency of a stronger one (a cluster of beating "
                        "peaks counts as one partial; default 0: keep all)")
    p.add_argument("--min-freq", type=float, default=50.0, metavar="HZ", help="lowest partial (default 50 Hz)")
    p.add_argument("--max-freq", type=float, default=None, metavar="HZ",
                   help="highest partial (default 16 kHz or 0.45 x the sample rate)")
    p.add_argument("--resolution", type=float, default=_DEFAULT.tet_resolution,
                   help=f"tet resolution (default {_DEFAULT.tet_resolution})")
    p.add_argument("--backend", default=_DEFAULT.tet_backend, help=f"tet backend (default {_DEFAULT.tet_backend})")
    p.add_argument("--mode-budget", type=int, default=400, help="modes computed for the matching (default 400)")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                   help="write calibration.md, calibration.json and calibration.png here")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_calibrate)
