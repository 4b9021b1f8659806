"""Before/after spectrograms for docs/calibration.md: a real recording next to a plain bar struck in the synthesizer,
once with the table's damping and once with the damping ``calibrate`` fitted to that recording.

    python experiments/results/calibration/spectrograms.py BENCH_DIR [NAME ...]

NAME: a folder of experiments/results/calibration/ (default: xylophone_c5 glockenspiel_g7 alum3_plate); writes
docs/figures/calibration_NAME.png.  Both synthesized bars use the fitted E (so their modes sit at the recording's
frequency scale) and the mesh, size and material of the calibration; only the damping differs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]
RESULTS = ROOT / "experiments" / "results" / "calibration"


def main(bench: Path, names: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from scipy.signal import spectrogram

    from experiments.calibrate_cmd import read_recording
    from experiments.modal_cmds import default_strike_point
    from synth.geometry.tetmesh import tetrahedralize
    from synth.materials import get_material
    from synth.sound.audio import Impact, synthesize_impacts
    from synth.sound.calibration import fitted_material
    from synth.sound.modal import modal_model

    for name in names:
        result = json.loads((RESULTS / name / "calibration.json").read_text())
        recording = bench / Path(result["recording"]).relative_to(Path(result["recording"]).parents[2])
        samples, rate = read_recording(recording, result.get("start_s"), result.get("end_s"))
        table = get_material(result["material"])
        fitted = fitted_material(table, result)
        before = table.with_values(youngs_modulus_pa=fitted.youngs_modulus_pa)
        mesh = tetrahedralize(result["mesh"], resolution=0.1)
        seconds = len(samples) / rate
        panels = [(f"recording: {recording.name}", samples)]
        for label, material in ((f"table damping ({table.damping_model})", before),
                                (f"fitted damping ({fitted.damping_model})", fitted)):
            model = modal_model(mesh, material, size_m=result["size_m"], mode_budget=100, sample_rate_hz=rate,
                                max_freq_hz=min(20_000.0, rate / 2))
            impact = Impact(time_s=0.01, impulse_ns=1e-3, direction=(0.0, 0.0, -1.0),
                            point=default_strike_point(model.vertices), contact_duration_s=1e-4)
            sound = synthesize_impacts(model, [impact], sample_rate_hz=rate, duration_s=seconds).samples
            panels.append((f"bar, {label}", sound))
        figure = Figure(figsize=(12, 3.4), dpi=90)
        axes = figure.subplots(1, 3, sharey=True)
        for ax, (title, x) in zip(axes, panels):
            f, t, power = spectrogram(np.asarray(x, dtype=np.float64), rate, nperseg=1024, noverlap=768)
            db = 10 * np.log10(power + 1e-30)
            ax.pcolormesh(t, f / 1000, db, vmin=db.max() - 70, vmax=db.max(), shading="auto", cmap="magma")
            ax.set_title(title, fontsize=8)
            ax.set_xlabel("time (s)")
            ax.set_ylim(0, min(8.0, rate / 2000))
        axes[0].set_ylabel("frequency (kHz)")
        figure.tight_layout()
        out = ROOT / "docs" / "figures" / f"calibration_{name}.png"
        figure.savefig(out)
        print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:] or ["xylophone_c5", "glockenspiel_g7", "alum3_plate"])
