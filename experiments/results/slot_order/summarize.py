"""results.md of the slot-order study (run.sh): the held-out accuracy of each variant, last and best epoch, per slot."""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
VARIANTS = {
    "sampling": "sampling order (before object_order)",
    "first_impact": "by first impact (the default)",
    "hungarian": "Hungarian matching (permutation-invariant loss)",
}


def main() -> None:
    rows, copies = [], HERE / "metrics"
    copies.mkdir(exist_ok=True)
    for name, label in VARIANTS.items():
        path = HERE / "runs" / name / "metrics.json"
        if not path.is_file():
            rows.append(f"| {label} | not run | | | | |")
            continue
        metrics = json.loads(path.read_text())
        keep = {k: metrics[k] for k in ("accuracy", "last_epoch", "best_epoch", "best_accuracy", "chance", "majority",
                                        "n_train", "n_test", "epochs", "seconds", "history", "config")}
        keep["report"] = {k: metrics["report"][k] for k in ("accuracy", "accuracy_per_slot", "accuracy_pooled",
                                                          "majority", "n_test_objects", "confusion")}
        (copies / f"{name}.json").write_text(json.dumps(keep, indent=1) + "\n")
        per_slot = " / ".join(f"{v:.2f}" for v in metrics["report"]["accuracy_per_slot"])
        rows.append(f"| {label} | {metrics['accuracy']:.3f} | {metrics['best_accuracy']:.3f} (epoch "
                    f"{metrics['best_epoch']}) | {per_slot} | {metrics['report']['majority']:.3f} | "
                    f"{metrics['seconds'] / 60:.0f} min |")
    text = "\n".join([
        "# Slot order on the 3-slot material task",
        "",
        "`configs/train/small_material_audio.yaml` (1,000 on-the-fly clips of the `small` recipe, 7 materials, 2 s,",
        "3 slots, 15 epochs, seed 0), the same clips and seeds in each row; only which object a slot is trained on",
        "differs. Accuracy is the held-out mean over slots of the per-slot accuracy (the engine's `accuracy`); the",
        "majority baseline predicts the most common training material for every object. Made by",
        "`experiments/results/slot_order/run.sh`; per-run metrics in `metrics/`.",
        "",
        "| Slot targets | Last epoch | Best epoch | Per slot (1 / 2 / 3), last epoch | Majority | Time |",
        "|---|---:|---:|---|---:|---:|",
        *rows,
        "",
    ])
    (HERE / "results.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
