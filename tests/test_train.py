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
from experiments.train import TRAIN_CONFIG_DIR, TrainingError, load_train_config, train, weights_digest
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
    # a constant rate: such a run may be resumed for more epochs (a scheduled one: test_resume_restores_the_scheduler)
    constant = {"optim.schedule": {"kind": "constant"}}
    config = load_train_config(_small_config(tmp_path), **{"optim.epochs": 3}, **constant)
    straight = train(config, tmp_path / "straight", show_progress=False)
    interrupted = load_train_config(_small_config(tmp_path), **{"optim.epochs": 2}, **constant)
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


# --- schedules, best epoch, auxiliary heads, the log-mel stream (on tiny in-memory clips: seconds) ---------------


class _ToyClips(torch.utils.data.Dataset):
    """Decaying noise bursts as samples (what av_models.data gives), two classes by decay time."""

    def __init__(self, n: int, seed: int, n_samples: int = 5000):
        generator = torch.Generator().manual_seed(seed)
        t = torch.arange(n_samples) / 22050.0
        self.samples = []
        for k in range(n):
            label = k % 2
            x = torch.randn(n_samples, generator=generator) * torch.exp(-t / (0.02 if label else 0.08))
            self.samples.append({"audio": x / x.abs().max(), "material": torch.tensor([label]),
                                 "attributes": torch.randint(0, 2, (1, 9), generator=generator).float(),
                                 "slot_mask": torch.tensor([True]), "index": k, "clip_id": f"toy_{k:03d}"})

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, k: int) -> dict:
        return self.samples[k]


def _toy_sources():
    return _ToyClips(16, seed=0), _ToyClips(4, seed=1), ("slow", "fast")


@pytest.fixture()
def no_plots(monkeypatch):
    """The toy runs skip the figures (tested by the runs above): matplotlib costs more than their training."""
    from av_models import training as engine

    for name in ("plot_confusion", "plot_curves", "plot_attributes"):
        monkeypatch.setattr(engine, name, lambda *args, **kwargs: None)


def _toy_run(tmp_path: Path, out: str, *, resume: bool = False, **changes) -> dict:
    from av_models.training import run_training

    config = load_train_config(_small_config(tmp_path, "toy", **{"optim.epochs": 3, "optim.batch_size": 8, "threads": 1}),
                               **changes)
    return run_training(config, tmp_path / out, _toy_sources, resume=resume, show_progress=False)


def _cosine_formula(lr, t, *, warmup, total, start=0.1, min_lr=0.0):
    if t < warmup:
        return lr * (start + (1 - start) * t / warmup)
    return min_lr + (lr - min_lr) * (1 + math.cos(math.pi * (t - warmup) / (total - warmup))) / 2


@pytest.mark.parametrize("kind", ["cosine", "step", "constant"])
def test_schedule_values_follow_the_formula(kind):
    from av_models.training import build_scheduler
    from experiments.train import ScheduleSpec

    steps, epochs, lr = 5, 6, 0.02
    spec = ScheduleSpec(kind=kind, warmup_epochs=1, step_epochs=2, gamma=0.5, min_lr=0.001)
    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=lr, momentum=0.9)
    scheduler = build_scheduler(optimizer, spec, epochs=epochs, steps_per_epoch=steps)
    seen = []
    for _ in range(epochs * steps):
        seen.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    warmup = steps
    for t, value in enumerate(seen):
        if kind == "cosine":
            expected = _cosine_formula(lr, t, warmup=warmup, total=epochs * steps, min_lr=0.001)
        elif t < warmup:
            expected = lr * (0.1 + 0.9 * t / warmup)
        elif kind == "step":
            expected = lr * 0.5 ** ((t - warmup) // (2 * steps))
        else:
            expected = lr
        assert value == pytest.approx(expected, rel=1e-9, abs=1e-15), (kind, t)
    assert build_scheduler(optimizer, ScheduleSpec(), epochs=epochs, steps_per_epoch=steps) is None


def test_resume_restores_the_scheduler_and_best_epoch_is_reported(tmp_path, monkeypatch, no_plots):
    from av_models import training as engine

    schedule = {"optim.schedule": {"kind": "cosine", "warmup_epochs": 1}, "optim.epochs": 2}
    straight = _toy_run(tmp_path, "straight", **schedule)

    class Stop(Exception):
        pass

    record = engine.record_epoch

    def stop_after_one(run, epoch, *args):
        record(run, epoch, *args)
        if epoch == 0:
            raise Stop

    monkeypatch.setattr(engine, "record_epoch", stop_after_one)
    with pytest.raises(Stop):
        _toy_run(tmp_path, "interrupted", **schedule)
    monkeypatch.setattr(engine, "record_epoch", record)
    assert torch.load(tmp_path / "interrupted" / "last.pt", weights_only=True)["scheduler"]["last_epoch"] == 2
    resumed = _toy_run(tmp_path, "interrupted", resume=True, **schedule)
    assert resumed["replica_weight_digests"] == straight["replica_weight_digests"]
    assert [(h["lr"], h["lr_last"]) for h in resumed["history"]] == [(h["lr"], h["lr_last"]) for h in straight["history"]]
    # 2 steps per epoch (16 clips, batch 8): warm-up over the first epoch, then cosine to 0 over the second
    expected = [(_cosine_formula(0.01, 2 * e, warmup=2, total=4), _cosine_formula(0.01, 2 * e + 1, warmup=2, total=4))
                for e in range(2)]
    assert [(h["lr"], h["lr_last"]) for h in straight["history"]] == [pytest.approx(pair, rel=1e-9) for pair in expected]
    rows = (tmp_path / "interrupted" / "log.csv").read_text().splitlines()
    assert rows[0].startswith("epoch,train_loss,train_accuracy,test_accuracy,chance,majority,lr,lr_last,")
    assert len(rows) == 3
    # the last and the best epoch
    accuracies = [h["test_accuracy"] for h in straight["history"]]
    assert straight["last_epoch"] == 2 and straight["accuracy"] == accuracies[-1]
    assert straight["best_accuracy"] == max(accuracies)
    assert straight["best_epoch"] == accuracies.index(max(accuracies)) + 1
    # a schedule spans the epochs: resuming with another number of epochs is refused
    with pytest.raises(TrainingError, match="config differs in optim.epochs"):
        _toy_run(tmp_path, "interrupted", resume=True, **{**schedule, "optim.epochs": 3})


def test_lever_off_training_step_is_plain_sgd(tmp_path, no_plots):
    """Today's config (no schedule, no auxiliary heads): one epoch of one batch gives the weights of one
    plain SGD step on the task's loss, bit for bit (the parameters; BatchNorm statistics are recalibrated)."""
    from av_models import training as engine
    from av_models.two_stream import TwoStreamNet

    config = load_train_config(_small_config(tmp_path, "toy", **{"optim.epochs": 1, "optim.batch_size": 16, "threads": 1}),
                               **{"optim.schedule": {"kind": "constant"}})
    assert config.optim.schedule.is_constant and config.aux_heads is None and config.audio_model == "soundnet8"
    torch.manual_seed(config.seed)
    model = TwoStreamNet(modality="audio", task="material", n_slots=1, n_classes=2)
    optimizer = torch.optim.SGD(model.parameters(), lr=config.optim.lr, momentum=config.optim.momentum)
    train_set = _toy_sources()[0]
    order = engine._epoch_order(len(train_set), config.seed, 0, engine._Dist())
    batch = torch.utils.data.default_collate([train_set[i] for i in order])
    model.train()
    loss = model.loss(model(audio=batch["audio"]), batch["material"], batch["slot_mask"])
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    engine.run_training(config, tmp_path / "run", _toy_sources, show_progress=False)
    trained = read_checkpoint(tmp_path / "run" / "checkpoint.pt").state_dict
    for name, value in model.named_parameters():
        assert torch.equal(trained[name], value.detach()), name


def test_aux_heads_and_the_logmel_stream_train(tmp_path, no_plots):
    from av_models.features import load_audio_network
    from av_models.logmel import LogMelCNN

    metrics = _toy_run(tmp_path, "aux", **{"optim.epochs": 1, "audio_model": "logmel_cnn",
                                           "aux_heads": {"decay": 0.1, "centroid": 0.1, "attributes": 0.5}})
    row = metrics["history"][0]
    for name in ("decay", "centroid", "attributes"):
        assert math.isfinite(row[f"aux_loss_{name}"]), name
    assert math.isfinite(row["train_loss"])
    checkpoint = read_checkpoint(tmp_path / "aux" / "checkpoint.pt")
    assert checkpoint.model_kwargs["aux_heads"] == ["decay", "centroid", "attributes"]
    assert checkpoint.model_kwargs["audio_model"] == "logmel_cnn"
    assert "aux.decay.weight" in checkpoint.state_dict
    assert isinstance(load_audio_network(tmp_path / "aux" / "checkpoint.pt").model, LogMelCNN)
    assert "aux_loss_decay" in (tmp_path / "aux" / "log.csv").read_text().splitlines()[0]


def test_schedule_audio_model_and_aux_head_configs_fail_clearly(tmp_path):
    path = _small_config(tmp_path)
    with pytest.raises(ConfigError, match="'kind' of TrainConfig.optim.schedule must be one of"):
        load_train_config(path, **{"optim.schedule": {"kind": "exponential"}})
    with pytest.raises(ConfigError, match="unknown key 'optim.schedule.warmup'"):
        load_train_config(path, **{"optim.schedule": {"kind": "cosine", "warmup": 1}})
    with pytest.raises(ConfigError, match="'warmup_epochs' of TrainConfig.optim.schedule must be an integer >= 0"):
        load_train_config(path, **{"optim.schedule": {"kind": "cosine", "warmup_epochs": -1}})
    with pytest.raises(ConfigError, match="'min_lr' of TrainConfig.optim.schedule must be < lr"):
        load_train_config(path, **{"optim.schedule": {"kind": "cosine", "min_lr": 0.5}})
    with pytest.raises(ConfigError, match="'audio_model' of TrainConfig must be one of"):
        load_train_config(path, audio_model="vggish")
    with pytest.raises(ConfigError, match=r"unknown key\(s\) aux_heads.size"):
        load_train_config(path, aux_heads={"size": 0.1})
    with pytest.raises(ConfigError, match="'decay' of TrainConfig.aux_heads must be > 0"):
        load_train_config(path, aux_heads={"decay": 0})
    with pytest.raises(ConfigError, match="task's targets"):
        load_train_config(path, task="attributes", aux_heads={"attributes": 1.0})
    with pytest.raises(ConfigError, match=r"'slot_matching' of TrainConfig must be one of \('fixed', 'hungarian'\)"):
        load_train_config(path, slot_matching="greedy")
    with pytest.raises(ConfigError, match=r"'slot_order' of TrainConfig.data must be one of \('first_impact', 'sampling'\)"):
        load_train_config(path, **{"data.slot_order": "random"})


def test_hungarian_matching_with_one_slot_trains_as_the_fixed_loss(tmp_path, no_plots):
    """One slot leaves nothing to match: the same weights, bit for bit, and the same evaluation."""
    fixed = _toy_run(tmp_path, "fixed", **{"optim.epochs": 1})
    matched = _toy_run(tmp_path, "matched", slot_matching="hungarian", **{"optim.epochs": 1})
    assert matched["accuracy"] == fixed["accuracy"]
    a, b = (read_checkpoint(tmp_path / name / "checkpoint.pt").state_dict for name in ("fixed", "matched"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_on_the_fly_without_keeping_clips_trains_the_same_whatever_the_workers(tmp_path, no_plots):
    """keep_in_memory: false (the GPU-sized configs): clips synthesized as the loader asks; the same batches, so
    the same weights, with 0 and 2 workers."""
    digests = []
    for workers in (0, 2):
        path = _small_config(tmp_path, f"stream{workers}", **{"data.keep_in_memory": False, "data.n_clips": 12,
                                                               "data.num_workers": workers, "optim.epochs": 1,
                                                               "optim.batch_size": 4, "threads": 1})
        metrics = train(load_train_config(path), tmp_path / f"stream{workers}", show_progress=False)
        assert metrics["n_train"] + metrics["n_test"] == 12
        digests.append(metrics["replica_weight_digests"][0])
    assert digests[0] == digests[1]


def test_runs_saved_before_slot_order_resume_only_in_sampling_order():
    from av_models.training import _comparable

    saved = load_train_config("small_material_audio").to_dict()
    del saved["data"]["slot_order"], saved["slot_matching"]
    assert _comparable(saved) == _comparable(load_train_config("small_material_audio", **{"data.slot_order": "sampling"}).to_dict())
    assert _comparable(saved) != _comparable(load_train_config("small_material_audio").to_dict())


def test_bundled_configs_schedule_their_learning_rate():
    """Every bundled config warms up and decays, but the four-epoch attributes CI config (docs/training.md)."""
    for path in sorted(TRAIN_CONFIG_DIR.glob("*.yaml")):
        schedule = load_train_config(path).optim.schedule
        if path.stem == "ci_attributes_av":
            assert schedule.is_constant
        else:
            assert schedule.kind == "cosine" and schedule.warmup_epochs == 1, path.name
