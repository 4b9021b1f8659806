"""The transfer recipe: material-balanced sampling, levers switched off from a training config, and the
multi-benchmark ``transfer_real`` study (its config checks, tables, acceptance lines and resumption)."""

from __future__ import annotations

import collections
import dataclasses
import json
import shutil

import pytest

from experiments import transfer_study
from experiments.paper import ExperimentConfig, load_experiment_config, run_experiment
from experiments.train import load_train_config
from synth.dataset.generate import DatasetConfig, clip_spec, load_dataset_config
from synth.errors import ConfigError
from synth.physics.scenes import load_scene, resolve_objects


def _first_materials(config, n=280):
    counts = collections.Counter()
    for index in range(n):
        scene, seed = clip_spec(config, 0, index)
        counts[resolve_objects(scene, seed=seed)[0].material.name] += 1
    return counts


def test_balance_materials_draws_every_material_about_equally_often():
    config = load_dataset_config("transfer_struck")
    assert config.balance == "materials" and config.to_dict()["balance"] == "materials"
    balanced = _first_materials(config)
    assert set(balanced) == set(config.materials)
    expected = sum(balanced.values()) / len(config.materials)
    assert max(balanced.values()) < 1.6 * expected and min(balanced.values()) > 0.6 * expected, balanced
    by_shape = _first_materials(dataclasses.replace(config, balance="shapes"))
    # drawing a shape first favours the materials many shapes have (steel) over those few have (polystyrene)
    assert by_shape["steel"] > 3 * by_shape["polystyrene"], by_shape


def test_default_balance_leaves_configs_and_scenes_as_they_were():
    config = load_dataset_config("ci_single")
    assert config.balance == "shapes" and "balance" not in config.to_dict()
    scene, _ = clip_spec(config, 0, 3)
    assert scene.sample.balance == "shapes"


def test_bad_balance_is_named():
    with pytest.raises(ConfigError, match="'balance' of DatasetConfig 'x' must be 'shapes' or 'materials'"):
        DatasetConfig(name="x", balance="categories")


def test_levers_off_switch_the_recipes_levers_off():
    from experiments.train import _dataset_config

    on = _dataset_config(load_train_config("transfer_audio"))
    assert on.strike is not None and on.material_variation is not None
    off = _dataset_config(load_train_config("transfer_audio", **{"data.levers_off": ["strike"]}))
    assert off.strike is None and off.material_variation == on.material_variation
    with pytest.raises(ConfigError, match="'levers_off' of TrainConfig.data must be a list of strike, material_variation"):
        load_train_config("transfer_audio", **{"data.levers_off": ["chain"]})
    with pytest.raises(ConfigError, match="only with source 'on_the_fly'"):
        load_train_config("transfer_audio", **{"data.source": "folder", "data.folder": "x",
                                               "data.levers_off": ["strike"]})


def test_scenarios_replace_the_recipes_scenarios():
    from experiments.train import _dataset_config
    from synth.dataset.generate import clip_spec

    singles = ["flat_ground_drop_one", "table_drop_one"]
    dataset = _dataset_config(load_train_config("transfer_audio", **{"data.scenarios": singles}))
    assert dataset.scenarios == tuple(singles) and dataset.strike is not None
    assert {clip_spec(dataset, 0, i)[0].name for i in range(12)} <= set(singles)
    with pytest.raises(ConfigError, match="unknown scenario"):
        _dataset_config(load_train_config("transfer_audio", **{"data.scenarios": ["flat_ground"]}))
    for bad in ("flat_ground_drop_one", []):
        with pytest.raises(ConfigError, match="'scenarios' of TrainConfig.data must be a non-empty list"):
            load_train_config("transfer_audio", **{"data.scenarios": bad})
    with pytest.raises(ConfigError, match="'scenarios' of TrainConfig.data: only with source 'on_the_fly'"):
        load_train_config("transfer_audio", **{"data.source": "folder", "data.folder": "x", "data.scenarios": singles})


def test_transfer_audio_recipe_is_what_the_issue_asks():
    config = load_train_config("transfer_audio")
    dataset = load_dataset_config(config.data.dataset)
    assert config.data.n_clips >= 10_000 and config.data.chain == "realistic"
    assert config.audio_model == "logmel_cnn" and config.optim.schedule.kind == "cosine"
    assert set(dataset.materials) == {"ceramic", "polystyrene", "steel", "mdf", "wood", "polycarbonate", "aluminum"}
    counts = {load_scene(s).sample.count for s in dataset.scenarios}
    assert 1 in counts and max(counts) > 1  # single objects and multi-object scenes
    study = load_experiment_config("transfer_real", "cpu")
    assert study.training_seeds == (0, 1, 2) and study.train_config == "transfer_audio"
    assert {"realbench", "synthetic_to_real", "fluidr3"} <= set(study.benchmarks)
    assert study.realbench_protocols == ("grouped", "leave-one-source-out")
    ablation = load_experiment_config("transfer_real", "ablation")
    assert len(ablation.ablation) >= 6 and ablation.training_seeds == study.training_seeds


@pytest.mark.parametrize("changes, message", [
    ({"benchmarks": ("fluidr3", "esc50")}, "'benchmarks' of ExperimentConfig 'x' must be a list of distinct"),
    ({"benchmarks": ("realbench",), "realbench_protocols": ("synthetic-to-real",)}, "'realbench_protocols'"),
    ({"benchmarks": ("realbench",), "realbench_classes": ("metal",)}, "at least two class names"),
    ({"benchmarks": ("realbench",), "ablation": ({"overrides": {}},)}, r"'ablation\[0\]'"),
    ({"benchmarks": ("realbench",), "ablation": ({"name": "a"}, {"name": "a"})}, "must be distinct"),
    ({"ablation": ({"name": "a"},)}, "needs 'benchmarks' beyond"),
    ({"benchmarks": ("realbench",), "s2r_clips": 3}, "'s2r_clips'"),
])
def test_study_config_errors(changes, message):
    with pytest.raises(ConfigError, match=message):
        ExperimentConfig(name="x", experiment="transfer_real", train_config="transfer_audio", modalities=("audio",),
                         **changes)


def test_variants_share_runs_when_they_train_alike():
    config = ExperimentConfig(name="x", experiment="transfer_real", train_config="transfer_audio",
                              modalities=("audio",), benchmarks=("realbench",), time_pooling="mean_std_max",
                              ablation=({"name": "Mean pooling", "time_pooling": "mean"},
                                        {"name": "chain off", "overrides": {"data.chain": "off"}}))
    variants = transfer_study._variants(config)
    assert [v["run_slug"] for v in variants] == ["all_on", "all_on", "chain_off"]
    assert [v["time_pooling"] for v in variants] == ["mean_std_max", "mean", "mean_std_max"]


def _fake_report(scores, *, majority=0.5, uniform=1 / 3, n=30):
    return {"results": {k: {"accuracy": v, "balanced_accuracy": v - 0.01, "effective_rank": 3.0}
                        for k, v in scores.items()},
            "chance": {"majority": majority, "uniform": uniform}, "n_clips": n, "class_counts": {"metal": n}}


def test_study_trains_once_per_run_reuses_baselines_and_resumes(tmp_path, monkeypatch):
    import experiments.probe
    import experiments.train

    trained, probed = [], []

    def fake_train(config, out, resume=False, show_progress=True):
        trained.append((config.seed, config.data.chain) + (("resumed",) if resume else ()))
        if resume and (out / "last.pt").read_bytes() == b"other config":
            raise experiments.train.TrainingError(f"cannot resume from {out / 'last.pt'}: the config differs in seed")
        out.mkdir(parents=True, exist_ok=resume)
        (out / "checkpoint.pt").write_bytes(b"x")
        metrics = {"accuracy": 0.5, "best_accuracy": 0.6, "best_epoch": 1, "seconds": 60.0, "n_train": 9,
                   "n_test": 1, "epochs": 1}
        (out / "metrics.json").write_text(json.dumps(metrics))
        return metrics

    def fake_run_transfer(manifest, *, checkpoint, layers, baselines, **kwargs):
        probed.append((str(checkpoint), tuple(baselines), kwargs["protocol"]))
        scores = {layer: 0.7 + 0.01 * int(layer[-1]) for layer in layers}
        if "mfcc" in baselines:
            scores["mfcc"] = 0.65
        if "random" in baselines:
            scores.update({f"random_{layer}": 0.6 for layer in layers})
        return _fake_report(scores)

    monkeypatch.setattr(experiments.train, "train", fake_train)
    monkeypatch.setattr(experiments.probe, "run_transfer", fake_run_transfer)
    for name in ("fluidr3", "realbench"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.csv").write_text("path,material\n")
    monkeypatch.setattr(transfer_study, "_benchmark_dirs", lambda config, out, show: {
        "fluidr3": tmp_path / "fluidr3", "realbench": tmp_path / "realbench"})
    config = ExperimentConfig(name="t", experiment="transfer_real", train_config="transfer_audio",
                              modalities=("audio",), training_seeds=(0, 1), layers=("conv1", "conv2"),
                              benchmarks=("fluidr3", "realbench"), realbench_protocols=("grouped",),
                              ablation=({"name": "chain off", "overrides": {"data.chain": "off"}},
                                        {"name": "mean pooling", "time_pooling": "mean"}))
    out = tmp_path / "out"
    result = run_experiment(config, out, show_progress=False)
    # two trainings per seed: all-on (shared with mean pooling) and chain off
    assert sorted(trained) == [(0, "off"), (0, "realistic"), (1, "off"), (1, "realistic")]
    # 3 variants x 2 seeds x 2 evaluations; baselines once per (evaluation, pooling): 2 x 2 = 4
    assert len(probed) == 12 and sum(1 for p in probed if p[1]) == 4
    acceptance = {(a["evaluation"], a["line"]): a for a in result["transfer"]["acceptance"]}
    line = acceptance[("realbench_grouped", "best trained layer >= best random layer + 10 points")]
    assert line["measured"] == pytest.approx((0.72 - 0.01) - (0.6 - 0.01)) and line["met"]
    assert acceptance[("fluidr3", "best trained layer above the majority class")]["met"]
    text = (out / "results.md").read_text()
    assert "| chain off |" in text and "Ablation: each lever off alone" in text and "(conv2)" in text
    trained.clear()
    probed.clear()
    again = run_experiment(config, out, show_progress=False)
    assert trained == [] and probed == []  # everything resumed from the run folders and evals/
    assert again["transfer"]["acceptance"] == result["transfer"]["acceptance"]
    # a fresh clone has the committed evaluations but no checkpoints: nothing is trained again
    shutil.rmtree(out / "runs")
    fresh = run_experiment(config, out, show_progress=False)
    assert trained == [] and probed == []
    assert fresh["transfer"]["acceptance"] == result["transfer"]["acceptance"]
    assert (out / "results.md").read_text() == text
    # a missing evaluation trains that (variant, seed) again, and only it
    (out / "evals" / "chain_off" / "seed1" / "realbench_grouped.json").unlink()
    run_experiment(config, out, show_progress=False)
    assert trained == [(1, "off")] and len(probed) == 1
    # an interrupted training (last.pt, no metrics.json) continues from its last epoch; a state of another
    # config is trained again from the start
    for state, expected in ((b"state", [(1, "off", "resumed")]), (b"other config", [(1, "off", "resumed"), (1, "off")])):
        trained.clear()
        run_dir = out / "runs" / "chain_off" / "seed1"
        (run_dir / "metrics.json").unlink()
        (run_dir / "last.pt").write_bytes(state)
        (out / "evals" / "chain_off" / "seed1" / "realbench_grouped.json").unlink()
        run_experiment(config, out, show_progress=False)
        assert trained == expected
    assert not (run_dir / "last.pt").exists()  # the fresh run's folder
