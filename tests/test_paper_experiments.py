"""``audible-shapes experiment``: the paper's experiments on tiny settings, their tables and files."""

from __future__ import annotations

import json

import pytest
from test_soundfont import _require_fluidr3

from experiments.paper import EXPERIMENTS, ExperimentConfig, load_experiment_config, run_experiment
from synth.errors import ConfigError

TINY = {"data.n_clips": 40, "optim.epochs": 1}


@pytest.mark.parametrize("name", EXPERIMENTS)
@pytest.mark.parametrize("size", ["small", "full"])
def test_bundled_configs_load(name, size):
    config = load_experiment_config(name, size)
    assert config.experiment == name


@pytest.mark.parametrize("name", ["material_recognition", "shape_attributes"])
def test_the_cpu_full_configs_generate_the_whole_sound20k_once_for_both(name):
    from experiments.train import load_train_config

    config = load_experiment_config(name, "cpu_full")
    assert config.modalities == ("audio",)
    assert config.generate == {"dataset": "sound20k", "n_clips": 20378, "seed": 0, "workers": 2,
                               "folder": "data/sound20k"}
    train = load_train_config(config.train_config)
    assert (train.modality, train.optim.lr, train.optim.momentum, train.optim.batch_size) == ("audio", 0.001, 0.9, 16)


def test_an_experiment_on_generated_clips_generates_once_and_resumes(tmp_path, monkeypatch):
    """The clips are generated into the folder once; a rerun neither generates nor trains again, and an
    interrupted training continues from its last epoch."""
    import experiments.train

    config = ExperimentConfig(name="gen", experiment="material_recognition", train_config="ci_material_audio",
                              modalities=("audio",), overrides={"optim.epochs": 2, "data.test_fraction": 0.25},
                              generate={"dataset": "tiny", "n_clips": 24, "seed": 3, "folder": str(tmp_path / "clips")})
    out = tmp_path / "out"
    first = run_experiment(config, out, show_progress=False)
    records = (tmp_path / "clips" / "manifest.jsonl").read_text().splitlines()
    assert len(records) == 24 and first["measured"]["audio"]["n_train"] + first["measured"]["audio"]["n_test"] == 24
    metrics = json.loads((out / "runs" / "audio" / "metrics.json").read_text())
    assert metrics["config"]["data"]["source"] == "folder" and metrics["epochs"] == 2
    calls = []
    real_train = experiments.train.train

    def spy(train_config, run_dir, *, resume=False, show_progress=True):
        calls.append(resume)
        return real_train(train_config, run_dir, resume=resume, show_progress=show_progress)

    monkeypatch.setattr(experiments.train, "train", spy)
    again = run_experiment(config, out, show_progress=False)
    assert calls == [] and again["measured"] == first["measured"]
    (out / "runs" / "audio" / "metrics.json").unlink()  # as if stopped after its last epoch was saved
    run_experiment(config, out, show_progress=False)
    assert calls == [True]
    with pytest.raises(ConfigError, match="audio only"):
        ExperimentConfig(name="x", experiment="material_recognition", train_config="ci_material_audio",
                         modalities=("av",), generate={"dataset": "tiny"})
    with pytest.raises(ConfigError, match="generate.n_clips"):
        ExperimentConfig(name="x", experiment="material_recognition", train_config="ci_material_audio",
                         modalities=("audio",), generate={"dataset": "tiny", "n_clips": 0})


def test_config_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: material_recognition\ntrain_config: ci_attributes_av\nmodalitys: [audio]\n")
    with pytest.raises(ConfigError, match="unknown key 'bad.modalitys'"):
        load_experiment_config("material_recognition", bad)
    with pytest.raises(ConfigError, match="not 'shape_attributes'"):
        load_experiment_config("shape_attributes", _write(tmp_path))
    with pytest.raises(ConfigError, match="unknown experiment"):
        load_experiment_config("sound_to_shape")
    with pytest.raises(ConfigError, match="transfer_real trains the audio stream only"):
        ExperimentConfig(name="x", experiment="transfer_real", train_config="ci_material_audio", modalities=("av",))


def _write(tmp_path):
    path = tmp_path / "material.yaml"
    path.write_text("experiment: material_recognition\ntrain_config: ci_attributes_av\n")
    return path


@pytest.mark.slow
def test_material_recognition_table_in_the_papers_layout(tmp_path):
    config = ExperimentConfig(name="tiny", experiment="material_recognition", train_config="ci_attributes_av",
                              modalities=("av",), overrides=TINY)
    result = run_experiment(config, tmp_path, show_progress=False)
    assert "| Paper (Sound-20K) | 14.3 | 68.5 |" in result["table"]
    measured = result["measured"]
    assert set(measured) == {"av"} and 0 <= measured["av"]["accuracy"] <= 1
    for name in ("results.md", "results.json", "command.txt", "av_confusion.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert json.loads((tmp_path / "results.json").read_text())["measured"]["av"]["n_test"] > 0
    assert "audible-shapes experiment material_recognition" in (tmp_path / "command.txt").read_text()


@pytest.mark.slow
def test_shape_attributes_table_has_every_attribute(tmp_path):
    config = ExperimentConfig(name="tiny", experiment="shape_attributes", train_config="ci_attributes_av",
                              modalities=("visual",), overrides=TINY)
    result = run_experiment(config, tmp_path, show_progress=False)
    header, _, paper, measured, majority = result["table"].splitlines()
    assert header.startswith("| Data | Input | Plane | ¬Plane | Cyl |") and header.endswith("| Avg |")
    assert paper.startswith("| Paper (Sound-20K) | Visual | 86.5 |") and paper.endswith("| 79.4 |")
    assert measured.startswith("| Measured | Visual |") and len(measured.split("|")) == len(header.split("|"))
    assert len(result["measured"]["visual"]["accuracy_per_attribute"]) == 9


@pytest.mark.slow
def test_transfer_real_compares_conv_features_with_the_baselines(tmp_path):
    _require_fluidr3()
    config = ExperimentConfig(name="tiny", experiment="transfer_real", train_config="ci_material_audio",
                              modalities=("audio",), overrides=TINY, folds=3, layers=("conv7",))
    result = run_experiment(config, tmp_path, show_progress=False)
    assert set(result["transfer"]["results"]) == {"mfcc", "random_conv7", "conv7"}
    assert result["transfer"]["classes"] == ["membrane", "metal", "wood"]
    assert (tmp_path / "confusion_conv7.png").is_file() and "| MFCC" in result["table"]


@pytest.mark.slow
def test_transfer_real_over_several_training_seeds(tmp_path):
    _require_fluidr3()
    config = ExperimentConfig(name="tiny", experiment="transfer_real", train_config="ci_material_audio",
                              modalities=("audio",), overrides=TINY, folds=3, repeats=2, layers=("conv7",),
                              baselines=("random",), training_seeds=(0, 5))
    result = run_experiment(config, tmp_path, show_progress=False)
    sweep = result["transfer"]["training_seeds"]["conv7"]
    assert set(sweep["accuracy_per_seed"]) == {"0", "5"} and len(sweep["difference_to_random_per_seed"]) == 2
    assert sweep["accuracy_per_seed"]["0"] == result["transfer"]["results"]["conv7"]["accuracy"]
    assert (tmp_path / "runs" / "audio_seed5" / "checkpoint.pt").is_file()
    assert "Across 2 training seeds (0, 5" in result["table"] and "| conv7 |" in result["table"]
    seeded = [json.loads((tmp_path / "runs" / d / "metrics.json").read_text()) for d in ("audio", "audio_seed5")]
    assert seeded[0]["config"]["seed"] == 0 and seeded[1]["config"]["seed"] == 5
    assert seeded[0]["replica_weight_digests"] != seeded[1]["replica_weight_digests"], "the seeds train different networks"


@pytest.mark.parametrize("seeds", [(), (1, 1), ("a",)])
def test_training_seeds_are_checked(seeds):
    with pytest.raises(ConfigError, match="'training_seeds'"):
        ExperimentConfig(name="x", experiment="transfer_real", train_config="ci_material_audio", modalities=("audio",),
                         training_seeds=seeds)
    with pytest.raises(ConfigError, match="transfer_real only"):
        ExperimentConfig(name="x", experiment="material_recognition", train_config="ci_material_audio",
                         training_seeds=(0, 1))
