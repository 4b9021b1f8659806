"""``audible-shapes quickstart`` end to end, on a shortened training run."""

from __future__ import annotations

import json
from pathlib import Path

from test_soundfont import _require_fluidr3

from experiments.cli import main
from experiments.quickstart import quickstart


def test_quickstart_runs_end_to_end_and_twice(tmp_path, capsys):
    _require_fluidr3()
    out = tmp_path / "qs"
    summary = quickstart(out, epochs=1, n_clips=48, folds=3, show_progress=False)
    saved = json.loads((out / "summary.json").read_text())
    assert saved["training"]["classes"] == ["steel", "wood", "polycarbonate", "ceramic"]
    assert 0.0 <= saved["training"]["accuracy"] <= 1.0 and saved["training"]["chance"] == 0.25
    assert set(saved["transfer"]["results"]) == {"mfcc", "random_conv5", "random_conv6", "random_conv7",
                                                 "conv5", "conv6", "conv7"}
    assert saved["transfer"]["classes"] == ["membrane", "metal", "wood"] and saved["transfer"]["n_clips"] >= 30
    assert (out / "run" / "checkpoint.pt").is_file() and (out / "transfer" / "results.md").is_file()
    assert summary["plots"] and all(Path(p).is_file() for p in summary["plots"])
    assert "FluidR3 transfer, conv7" in (out / "summary.md").read_text()
    # a second run replaces the run and the report (train refuses an existing run folder otherwise)
    assert main(["quickstart", "-o", str(out), "--epochs", "1", "--n-clips", "48", "--folds", "3"]) == 0
    printed = capsys.readouterr().out
    assert "held-out synthetic material accuracy" in printed and "FluidR3 transfer, mfcc" in printed
