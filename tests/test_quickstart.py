"""``audible-shapes quickstart`` end to end, on a shortened training run."""

from __future__ import annotations

import pytest

import json
from pathlib import Path

from test_soundfont import _require_fluidr3

from experiments.cli import main
from experiments.quickstart import _table, quickstart


@pytest.mark.slow
def test_quickstart_runs_end_to_end_and_twice(tmp_path, capsys):
    _require_fluidr3()
    out = tmp_path / "qs"
    summary = quickstart(out, epochs=1, n_clips=48, folds=3, repeats=1, show_progress=False)
    saved = json.loads((out / "summary.json").read_text())
    assert saved["training"]["classes"] == ["steel", "wood", "polycarbonate", "ceramic"]
    assert 0.0 <= saved["training"]["accuracy"] <= 1.0 and saved["training"]["chance"] == 0.25
    layers = [f"conv{k}" for k in range(1, 8)]
    assert set(saved["transfer"]["results"]) == {"mfcc", *layers, *(f"random_{layer}" for layer in layers)}
    assert saved["training"]["config"] == "ci_transfer_audio"
    assert saved["transfer"]["classes"] == ["membrane", "metal", "wood"] and saved["transfer"]["n_clips"] >= 30
    assert (out / "run" / "checkpoint.pt").is_file() and (out / "transfer" / "results.md").is_file()
    assert summary["plots"] and all(Path(p).is_file() for p in summary["plots"])
    assert "FluidR3 transfer, conv7" in (out / "summary.md").read_text()
    # a second run replaces the run and the report (train refuses an existing run folder otherwise)
    assert main(["quickstart", "-o", str(out), "--epochs", "1", "--n-clips", "48", "--folds", "3", "--repeats", "1"]) == 0
    printed = capsys.readouterr().out
    assert "held-out synthetic material accuracy" in printed and "FluidR3 transfer, mfcc" in printed


def test_summary_table_lists_training_and_every_transfer_feature():
    summary = {"training": {"classes": ["steel", "wood"], "accuracy": 0.75, "chance": 0.5, "majority": 0.55},
               "transfer": {"n_clips": 60, "chance": {"majority": 0.567, "uniform": 1 / 3},
                            "results": {"mfcc": {"accuracy": 0.83, "std": 0.063}, "conv7": {"accuracy": 0.5, "std": 0.1}}}}
    lines = _table(summary).splitlines()
    assert lines[2] == "| held-out synthetic material accuracy (2 materials) | 75.0 % (chance 50.0 %, majority 55.0 %) |"
    assert lines[3] == "| FluidR3 transfer, mfcc (60 real clips, linear SVM) | 83.0 ± 6.3 % (chance 56.7 % majority / 33.3 % 1/k) |"
    assert lines[4].startswith("| FluidR3 transfer, conv7 ") and len(lines) == 5
