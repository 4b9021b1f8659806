"""Training: the two CI configs learn, runs resume exactly, torchrun keeps replicas identical."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from av_models.checkpoint import read_checkpoint
from experiments.cli import main
from experiments.train import TRAIN_CONFIG_DIR, load_train_config, train, weights_digest
from synth.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def _small_config(tmp_path: Path, name: str = "small_run", **changes) -> Path:
    """The CI material config shrunk to a few dozen clips (for the mechanics, not the accuracy)."""
    data = yaml.safe_load((TRAIN_CONFIG_DIR / "ci_material_audio.yaml").read_text())
    data["name"] = name
    data["data"].update(n_clips=40, test_fraction=0.3)
    data["optim"].update(epochs=2, batch_size=8)
    for key, value in changes.items():
        *parents, leaf = key.split(".")
        node = data
        for parent in parents:
            node = node[parent]
        node[leaf] = value
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())


def _check_run_folder(run: Path, task: str) -> None:
    for name in ("checkpoint.pt", "metrics.json", "log.csv", "last.pt", "curves.png"):
        assert (run / name).is_file(), name
    assert (run / ("confusion.png" if task == "material" else "attributes.png")).is_file()
    assert any((run / "tensorboard").iterdir())
    checkpoint = read_checkpoint(run / "checkpoint.pt")  # weights_only=True inside
    assert checkpoint.model_name == "two_stream_net" and checkpoint.model_kwargs["task"] == task
    assert checkpoint.config["train_config"]["task"] == task
    metrics = _metrics(run)
    for key in ("task", "modality", "accuracy", "chance", "n_train", "n_test", "majority"):
        assert key in metrics, key
    rows = (run / "log.csv").read_text().strip().splitlines()
    assert rows[0].startswith("epoch,train_loss") and len(rows) == 1 + metrics["epochs"]


@pytest.mark.slow
def test_ci_material_audio_reaches_twice_chance(tmp_path, capsys):
    run = tmp_path / "material"
    assert main(["train", "ci_material_audio", "--out", str(run), "--quiet"]) == 0
    metrics = _metrics(run)
    _check_run_folder(run, "material")
    assert metrics["task"] == "material" and metrics["modality"] == "audio"
    assert metrics["chance"] == pytest.approx(0.25)
    assert metrics["n_train"] + metrics["n_test"] == 320 and metrics["n_test"] >= 50
    assert metrics["accuracy"] >= 2 * metrics["chance"], metrics["history"]
    assert metrics["accuracy"] > metrics["majority"] + 0.2
    assert "held-out accuracy" in capsys.readouterr().out


@pytest.mark.slow
def test_ci_attributes_av_beats_the_majority_baseline(tmp_path):
    run = tmp_path / "attributes"
    assert main(["train", "ci_attributes_av", "--out", str(run), "--quiet"]) == 0
    metrics = _metrics(run)
    _check_run_folder(run, "attributes")
    assert metrics["task"] == "attributes" and metrics["modality"] == "av"
    report = metrics["report"]
    assert len(report["accuracy_per_attribute"]) == 9
    assert math.isclose(report["mean_per_attribute"], sum(report["accuracy_per_attribute"].values()) / 9)
    assert metrics["accuracy"] > metrics["majority"], metrics["history"]


@pytest.mark.slow
def test_resume_continues_to_the_same_weights(tmp_path):
    config = load_train_config(_small_config(tmp_path), **{"optim.epochs": 3})
    straight = train(config, tmp_path / "straight", show_progress=False)
    interrupted = load_train_config(_small_config(tmp_path), **{"optim.epochs": 2})
    train(interrupted, tmp_path / "resumed", show_progress=False)
    resumed = train(config, tmp_path / "resumed", resume=True, show_progress=False)
    assert [h["epoch"] for h in resumed["history"]] == [1, 2, 3]
    assert resumed["replica_weight_digests"] == straight["replica_weight_digests"]
    assert resumed["accuracy"] == straight["accuracy"]
    assert read_checkpoint(tmp_path / "resumed" / "checkpoint.pt").state_dict.keys() == \
        read_checkpoint(tmp_path / "straight" / "checkpoint.pt").state_dict.keys()


def test_run_folder_is_not_overwritten_and_resume_checks_the_config(tmp_path, capsys):
    path = _small_config(tmp_path, **{"optim.epochs": 1})
    run = tmp_path / "run"
    assert main(["train", str(path), "--out", str(run), "--quiet"]) == 0
    assert main(["train", str(path), "--out", str(run), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["train", str(path), "--out", str(run), "--quiet", "--seed", "5", "--resume"]) == 2
    assert "config differs in seed" in capsys.readouterr().err
    assert main(["train", str(path), "--out", str(tmp_path / "none"), "--quiet", "--resume"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_train_on_a_generated_folder(tmp_path):
    from synth.dataset.generate import generate_dataset, load_dataset_config

    folder = tmp_path / "clips"
    generate_dataset(load_dataset_config("ci_single"), folder, n_clips=16, seed=3, workers=1)
    run = tmp_path / "run"
    assert main(["train", str(_small_config(tmp_path, **{"optim.epochs": 1, "data.test_fraction": 0.25})),
                 "--data", str(folder), "--out", str(run), "--quiet"]) == 0
    metrics = _metrics(run)
    assert metrics["n_train"] + metrics["n_test"] == 16 and metrics["n_test"] > 0
    assert metrics["config"]["data"]["source"] == "folder"


def test_bad_configs_and_devices_fail_clearly(tmp_path, capsys):
    bad = _small_config(tmp_path, "bad")
    data = yaml.safe_load(bad.read_text())
    data["optim"]["learning_rate"] = 0.1
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"unknown key 'optim.learning_rate'"):
        load_train_config(bad)
    with pytest.raises(ConfigError, match="'lr' of TrainConfig.optim must be > 0"):
        load_train_config(_small_config(tmp_path), **{"optim.lr": 0.0})
    with pytest.raises(ConfigError, match="neither a file nor bundled"):
        load_train_config("no_such_config")
    if not torch.cuda.is_available():
        assert main(["train", str(_small_config(tmp_path)), "--device", "cuda", "--out", str(tmp_path / "x")]) == 2
        assert "no CUDA device" in capsys.readouterr().err
        assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_torchrun_two_processes_keep_replicas_identical(tmp_path):
    path = _small_config(tmp_path, "ddp", **{"optim.epochs": 2, "threads": 1})
    run = tmp_path / "ddp_run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         "-m", "experiments.cli", "train", str(path), "--out", str(run), "--quiet"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    metrics = _metrics(run)
    assert metrics["world_size"] == 2
    digests = metrics["replica_weight_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert metrics["replicas_identical"] is True
    # the saved weights are those replicas' weights
    checkpoint = read_checkpoint(run / "checkpoint.pt")
    from av_models.two_stream import TwoStreamNet

    model = TwoStreamNet(**checkpoint.model_kwargs)
    model.load_state_dict(checkpoint.state_dict)
    assert weights_digest(model) == digests[0]


def test_clips_synthesized_once_serve_every_modality(monkeypatch):
    """The paper experiments train A, V and A+V on one clip set: clips with images are synthesized once."""
    import dataclasses

    from av_models import training as train_module
    from av_models.data import OnTheFlyClips
    from synth.dataset.generate import load_dataset_config

    config = dataclasses.replace(load_dataset_config("ci_single"), video_resolution=(16, 16))
    calls = []
    original = OnTheFlyClips.sample
    monkeypatch.setattr(OnTheFlyClips, "sample", lambda self, i: calls.append((self.modality, i)) or original(self, i))
    monkeypatch.setattr(train_module, "_SAMPLE_MEMO", {})

    def synthesize(modality, seed=3, indices=(0, 1, 2)):
        stream = OnTheFlyClips(config, seed=seed, n_clips=4, modality=modality, materials=config.materials)
        return train_module._synthesize(stream, list(indices), workers=0, desc="", show=False)

    visual = synthesize("visual")
    assert len(calls) == 3 and "image" in visual[0]
    assert synthesize("av") is visual and synthesize("audio") is visual
    assert len(calls) == 3
    synthesize("audio", seed=4)  # other clips: synthesized
    assert len(calls) == 6
    monkeypatch.setattr(train_module, "_SAMPLE_MEMO", {})
    audio_only = synthesize("audio")  # audio-only clips have the same audio as the shared ones
    assert len(calls) == 9 and "image" not in audio_only[0]
    for k in range(3):
        assert torch.equal(audio_only[k]["audio"], visual[k]["audio"])
    assert synthesize("visual") is not audio_only  # audio-only samples never serve a visual model
