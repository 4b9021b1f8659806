"""transfer's evaluation protocols: leave-one-source-out, class-balanced weights and balanced accuracy,
baselines without a checkpoint; on features and manifests whose answers are known."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import soundfile

from av_models.probing import TransferError, evaluate_features, plan_folds, plan_leave_one_source_out
from experiments.cli import main
from experiments.probe import format_markdown, run_transfer


def test_leave_one_source_out_holds_out_each_source_once():
    labels = np.array([0, 1, 0, 1, 0, 1, 0, 1, 2])
    sources = np.array(["a", "a", "b", "b", "c", "c", "c", "c", "c"])
    plan = plan_leave_one_source_out(labels, sources, label_names=("metal", "wood", "glass"))
    assert plan.fold_names == ("a", "b", "c") and plan.kind == "LeaveOneSourceOut" and plan.n_splits == 3
    for name, (train, test) in zip(plan.fold_names, plan.splits):
        assert set(sources[test]) == {name} and name not in set(sources[train])
        assert len(train) + len(test) == len(labels)
    assert "glass only in c" in plan.note
    assert "leave one source out (3 sources" in plan.describe()


def test_leave_one_source_out_errors():
    labels = np.array([0, 1, 0, 1])
    with pytest.raises(TransferError, match="needs a 'source' column"):
        plan_leave_one_source_out(labels, None)
    with pytest.raises(TransferError, match="at least 2 sources"):
        plan_leave_one_source_out(labels, ["a"] * 4)
    with pytest.raises(TransferError, match="holding out source 'a' leaves training clips of a single class"):
        plan_leave_one_source_out(labels, ["x", "a", "x", "a"])


def test_balanced_accuracy_of_uninformative_features_is_one_over_k():
    """Constant features: the SVM can only predict one class, so accuracy is that class's share and balanced
    accuracy exactly 1/k; class weights do not change that."""
    labels = np.array([0] * 24 + [1] * 8)
    features = np.ones((32, 3))
    plan = plan_folds(labels, n_splits=4, seed=0)
    for balanced in (False, True):
        result = evaluate_features(features, labels, plan=plan, balanced=balanced)
        assert result["balanced_accuracy"] == pytest.approx(0.5)
        assert result["pooled_balanced_accuracy"] == pytest.approx(0.5)
        assert len(result["fold_balanced_accuracies"]) == 4 and result["balanced"] is balanced
    unweighted = evaluate_features(features, labels, plan=plan)
    assert unweighted["accuracy"] == pytest.approx(0.75)


def test_balanced_weights_help_the_small_class():
    """A small class whose feature overlaps the big one: weighting it raises its recall, and balanced accuracy."""
    rng = np.random.default_rng(0)
    labels = np.array([0] * 120 + [1] * 12)
    features = np.concatenate([rng.normal(0, 1, 120), rng.normal(1.2, 1, 12)])[:, None]
    plan = plan_folds(labels, n_splits=4, seed=0)
    plain = evaluate_features(features, labels, plan=plan, c_grid=(1.0,))
    weighted = evaluate_features(features, labels, plan=plan, c_grid=(1.0,), balanced=True)
    assert weighted["balanced_accuracy"] > plain["balanced_accuracy"] + 0.1
    assert np.array(weighted["confusion"])[1, 1] > np.array(plain["confusion"])[1, 1]


def tone_manifest(tmp_path, *, sources=("s1", "s2", "s3"), confounded=False):
    """Clips whose class is plain from the spectrum: 'metal' rings at 3-4 kHz, 'wood' thuds at 150-250 Hz;
    each source adds its own noise floor and gain (a recording chain)."""
    rng = np.random.default_rng(1)
    rate = 22050
    t = np.arange(int(0.4 * rate)) / rate
    rows = []
    for s_index, source in enumerate(sources):
        for label, band in (("metal", (3000, 4000)), ("wood", (150, 250))):
            if confounded and label != ("metal", "wood")[s_index % 2]:
                continue
            for k in range(6):
                f = rng.uniform(*band)
                x = np.exp(-t / 0.08) * np.sin(2 * np.pi * f * t) + (0.003 + 0.01 * s_index) * rng.normal(size=len(t))
                path = tmp_path / f"{source}_{label}_{k}.wav"
                soundfile.write(path, (0.3 + 0.2 * s_index) * x / np.max(np.abs(x)), rate)
                rows.append({"path": path.name, "label": label, "group": f"{source}/{label}_{k // 2}", "source": source})
    manifest = tmp_path / "manifest.csv"
    with open(manifest, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["path", "label", "group", "source"])
        writer.writeheader()
        writer.writerows(rows)
    return manifest


@pytest.mark.parametrize("protocol", ["grouped", "leave-one-source-out"])
def test_transfer_protocols_on_a_manifest_with_a_known_answer(tmp_path, protocol):
    manifest = tone_manifest(tmp_path)
    report = run_transfer(manifest, checkpoint=None, layers=(), baselines=("mfcc",), protocol=protocol,
                          n_splits=3, progress=False)
    mfcc = report["results"]["mfcc"]
    assert mfcc["accuracy"] == 1.0 and mfcc["balanced_accuracy"] == 1.0
    assert report["protocol"] == protocol and report["chance"]["uniform"] == 0.5
    if protocol == "leave-one-source-out":
        assert report["folds"]["fold_names"] == ["s1", "s2", "s3"] and report["folds"]["fold_sizes"] == [12, 12, 12]
        assert "| s2 | 12 | 100.0 / 100.0 |" in format_markdown(report)
    else:
        assert report["folds"]["fold_names"] is None


def test_transfer_cli_baselines_only_json(tmp_path, capsys):
    manifest = tone_manifest(tmp_path)
    assert main(["transfer", "--clips", str(manifest), "--baselines", "mfcc,random", "--protocol",
                 "leave-one-source-out", "--balanced", "--json", "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["features"] == ["mfcc", "random_conv5", "random_conv6", "random_conv7"]
    for name in report["features"]:
        assert {"accuracy", "std", "balanced_accuracy"} <= set(report["results"][name])
    assert report["balanced"] is True and report["settings"]["checkpoint"] is None


def test_transfer_cli_errors(tmp_path, capsys):
    confounded = tone_manifest(tmp_path, sources=("s1", "s2"), confounded=True)  # s1 all metal, s2 all wood
    assert main(["transfer", "--clips", str(confounded), "--baselines", "mfcc", "--protocol",
                 "leave-one-source-out", "--no-progress"]) == 2
    assert "leaves training clips of a single class" in capsys.readouterr().err
    assert main(["transfer", "--clips", str(confounded), "--layers", "conv5", "--no-progress"]) == 2
    assert "argument --checkpoint: required for --layers" in capsys.readouterr().err
