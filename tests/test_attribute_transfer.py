"""The paper's Table 2 path end to end: single-object training on rendered silhouettes (one channel) and on
audio, stand-in videos with another look (recordings/standin.py), `audible-shapes evaluate` with OpenCV
background subtraction, and `audible-shapes experiment attribute_transfer` -- at a tiny scale."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from experiments.cli import main
from experiments.paper import load_experiment_config
from recordings.standin import StandinLook, build_standin_videos, render_standin
from synth.errors import ConfigError
from synth.geometry.attributes import ATTRIBUTE_NAMES

TINY = """name: tiny
experiment: attribute_transfer
description: tiny
train_config: single_attributes_silhouette
modalities: [audio, visual]
overrides: {data.n_clips: 16, data.test_fraction: 0.25, optim.epochs: 1, optim.batch_size: 4}
standin_clips: 3
standin_seed: 1001
standin_look: {resolution: [64, 64]}
"""


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    root = tmp_path_factory.mktemp("table2")
    config = root / "tiny.yaml"
    config.write_text(TINY)
    out = root / "out"
    assert main(["experiment", "attribute_transfer", "--config", str(config), "-o", str(out), "--quiet"]) == 0
    return out


def test_the_experiment_writes_table_2(experiment):
    result = json.loads((experiment / "results.json").read_text())
    assert result["experiment"] == "attribute_transfer" and result["modalities"] == ["audio", "visual"]
    for m in ("audio", "visual"):
        standin = result["measured"][m]["standin"]
        assert set(standin["accuracy_per_attribute"]) == set(ATTRIBUTE_NAMES)
        assert standin["n_test_objects"] == 3
        assert all(0.0 <= v <= 1.0 for v in standin["majority_per_attribute"].values())
        assert (experiment / f"{m}_standin_attributes.png").is_file()
    assert result["measured"]["visual"]["silhouettes"] == "mog2"
    assert result["measured"]["audio"]["silhouettes"] == "off"
    markdown = (experiment / "results.md").read_text()
    assert "Paper (Physics 101, falling)" in markdown and "Majority (stand-in videos)" in markdown
    assert "not real video" in markdown


def test_the_silhouette_model_has_a_one_channel_visual_stream(experiment):
    stored = torch.load(experiment / "runs" / "visual" / "checkpoint.pt", weights_only=True)
    assert stored["model_kwargs"]["visual_in_channels"] == 1
    conv1 = [v for k, v in stored["state_dict"].items() if k.endswith("conv1.weight") and v.ndim == 4]
    assert conv1 and conv1[0].shape[1] == 1


def test_the_stand_in_manifest_and_its_determinism(experiment, tmp_path):
    manifest = experiment / "standin" / "manifest.csv"
    rows = list(csv.DictReader(manifest.open()))
    assert len(rows) == 3 and {"video", "background", *ATTRIBUTE_NAMES} <= set(rows[0])
    assert all(r["source"] == "standin/ci_single" for r in rows)
    before = {p.name: p.stat().st_mtime_ns for p in (experiment / "standin" / "clips").glob("*/video.mp4")}
    build_standin_videos(experiment / "standin", n_clips=3, look=StandinLook(resolution=(64, 64)))  # resumes
    after = {p.name: p.stat().st_mtime_ns for p in (experiment / "standin" / "clips").glob("*/video.mp4")}
    assert before == after
    from synth.dataset.generate import generate_clip, load_dataset_config

    clip = generate_clip(load_dataset_config("ci_single"), 1001, 0, video=False)
    look = StandinLook(resolution=(32, 32), chain=None)
    frames, plate, audio = render_standin(clip, look)
    again = render_standin(clip, look)
    assert np.array_equal(frames, again[0]) and np.array_equal(plate, again[1])
    assert frames.shape[1:] == (32, 32, 3) and plate.shape == (1, 32, 32, 3)
    assert np.array_equal(audio, np.asarray(clip.audio, np.float32))
    with pytest.raises(ValueError, match="resolution"):
        StandinLook(resolution=(15, 16))


def test_evaluate_command(experiment, tmp_path, capsys):
    manifest = experiment / "standin" / "manifest.csv"
    out = tmp_path / "eval"
    assert main(["evaluate", "--checkpoint", str(experiment / "runs" / "visual" / "checkpoint.pt"),
                 "--clips", str(manifest), "-o", str(out)]) == 0
    assert "Majority of these clips" in capsys.readouterr().out
    result = json.loads((out / "results.json").read_text())
    assert result["silhouettes"] == "mog2" and result["n_clips"] == 3 and result["video_resolution"] == [64, 64]
    assert (out / "attributes.png").is_file()
    recorded = json.loads((experiment / "results.json").read_text())["measured"]["visual"]["standin"]
    assert result["report"]["accuracy_per_attribute"] == recorded["accuracy_per_attribute"]
    # RGB frames into a silhouette model: refused, as is background subtraction for an audio model
    assert main(["evaluate", "--checkpoint", str(experiment / "runs" / "visual" / "checkpoint.pt"),
                 "--clips", str(manifest), "--silhouettes", "off"]) == 2
    assert "3-channel input" in capsys.readouterr().err
    assert main(["evaluate", "--checkpoint", str(experiment / "runs" / "audio" / "checkpoint.pt"),
                 "--clips", str(manifest), "--silhouettes", "knn"]) == 2
    assert "no visual input" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="file not found"):
        main(["evaluate", "--checkpoint", str(tmp_path / "none.pt"), "--clips", str(manifest)])


def test_experiment_config_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.replace("standin_look: {resolution: [64, 64]}", "standin_look: {zoom: 2}"))
    with pytest.raises(ConfigError, match="unknown field"):
        load_experiment_config("attribute_transfer", bad)
    bad.write_text(TINY.replace("standin_clips: 3", "standin_clips: 1"))
    with pytest.raises(ConfigError, match="standin_clips"):
        load_experiment_config("attribute_transfer", bad)
    assert load_experiment_config("attribute_transfer", "small").modalities == ("audio", "visual")


def test_evaluate_takes_the_frame_size_from_the_generated_folder_it_trained_from(tmp_path):
    import yaml

    from experiments.evaluate_cmd import _training_setup
    from experiments.train import load_train_config
    from synth.dataset.generate import load_dataset_config

    folder = tmp_path / "generated"
    folder.mkdir()
    recipe = load_dataset_config("tiny", video_resolution=[48, 32], appearance="silhouette", duration_s=1.5)
    (folder / "config.yaml").write_text(yaml.safe_dump({"config": recipe.to_dict(), "seed": 0, "video": True}))
    # a training config that sets no frame size or look of its own
    config = load_train_config("sound20k_attributes_av", **{"data.source": "folder", "data.folder": str(folder)})
    setup = _training_setup(config)
    assert setup == {"video_resolution": (48, 32), "appearance": "silhouette", "duration_s": 1.5}
    # a folder that is not here: the documented default size
    elsewhere = load_train_config("sound20k_attributes_av",
                                  **{"data.source": "folder", "data.folder": str(tmp_path / "gone")})
    assert _training_setup(elsewhere)["video_resolution"] == (224, 224)
