"""Training on real clips: ManifestClips (a CSV manifest's audio, video and labels as samples) and
``audible-shapes train CONFIG --data manifest:PATH``.

The clips are made here: decaying noise bursts whose decay time depends on the label ("metal" rings, "wood"
does not), written as WAV files, and two short videos (one dark, one bright) made with synth.image.video.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import soundfile
import torch

from av_models.data import SAMPLE_RATE_HZ, DataError, ManifestClips, group_split
from experiments.cli import main
from recordings.realdata import ManifestError, load_manifest
from synth.geometry.attributes import ATTRIBUTE_NAMES
from synth.image.video import write_video

N_GROUPS = 12  # objects, 3 clips each


def _burst(label: str, k: int) -> np.ndarray:
    rng = np.random.default_rng(k)
    t = np.arange(int(0.5 * SAMPLE_RATE_HZ)) / SAMPLE_RATE_HZ
    tau = 0.15 if label == "metal" else 0.01
    return (0.5 * rng.standard_normal(t.size) * np.exp(-t / tau)).astype(np.float32)


@pytest.fixture(scope="module")
def manifest(tmp_path_factory):
    root = tmp_path_factory.mktemp("real")
    for name, level in (("dark", 40), ("bright", 200)):
        write_video(root / f"{name}.mp4", np.full((6, 32, 48, 3), level, dtype=np.uint8), fps=10.0)
    rows = []
    for g in range(N_GROUPS):
        label = ("metal", "wood")[g % 2]
        for c in range(3):
            k = 3 * g + c
            soundfile.write(root / f"clip_{k:02d}.wav", _burst(label, k), SAMPLE_RATE_HZ, subtype="FLOAT")
            rows.append({"path": f"clip_{k:02d}.wav", "label": label, "group": f"object_{g:02d}",
                         "video": "dark.mp4" if label == "wood" else "bright.mp4",
                         **{a: str(int(label == "metal" and a == "has_hole")) for a in ATTRIBUTE_NAMES}})
    path = root / "manifest.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def test_samples_targets_and_the_split_by_group(manifest):
    clips = ManifestClips(manifest, duration_s=0.5)
    assert clips.materials == ("metal", "wood") and len(clips) == 3 * N_GROUPS
    sample = clips[0]
    assert sample["audio"].shape == (SAMPLE_RATE_HZ // 2,) and float(sample["audio"].abs().max()) == 1.0
    assert sample["material"].tolist() == [0] and sample["slot_mask"].tolist() == [True]
    assert sample["attributes"][0, ATTRIBUTE_NAMES.index("has_hole")] == 1 and sample["attributes"].sum() == 1
    train, test = (ManifestClips(manifest, split=s, test_fraction=0.3) for s in ("train", "test"))
    groups = {s: {c.group for c in d.clips} for s, d in (("train", train), ("test", test))}
    assert len(train) + len(test) == len(clips) and groups["train"].isdisjoint(groups["test"]) and groups["test"]
    assert all(group_split(g, test_fraction=0.3) == "test" for g in groups["test"])


def test_frames_come_from_the_video_column(manifest):
    clips = ManifestClips(manifest, modality="av", video_resolution=(24, 16))
    by_label = {}
    for k in range(len(clips)):
        sample = clips[k]
        assert sample["image"].shape == (3, 16, 24)
        by_label.setdefault(int(sample["material"][0]), []).append(float(sample["image"].mean()))
    metal, wood = np.mean(by_label[0]), np.mean(by_label[1])
    assert metal > 0.6 > 0.3 > wood  # bright and dark videos, within H.264's error
    k_frames = ManifestClips(manifest, modality="visual", frames_per_clip=3, video_resolution=(24, 16))[0]["image"]
    assert k_frames.shape == (3, 3, 16, 24)


def test_bad_manifests_fail_clearly(manifest):
    with pytest.raises(DataError, match=r"label 'metal' is not in materials \('wood',\)"):
        ManifestClips(manifest, materials=["wood"])
    text = manifest.read_text().splitlines()
    header = text[0].split(",")
    rows = [",".join(v for h, v in zip(header, line.split(",")) if h != "video") for line in text]
    local = manifest.parent / "no_video.csv"
    local.write_text("\n".join(rows) + "\n")
    with pytest.raises(DataError, match=r"row 2: no 'video' cell, and modality='av' needs frames"):
        ManifestClips(local, modality="av")
    no_attributes = manifest.parent / "no_attributes.csv"
    no_attributes.write_text("path,label\nclip_00.wav,metal\n")
    with pytest.raises(DataError, match=r"row 2: the attributes task needs the attribute column\(s\) \['has_planarity'"):
        ManifestClips(no_attributes, attributes_required=True)
    bad_bit = manifest.parent / "bad_bit.csv"
    bad_bit.write_text("path,label,has_hole\nclip_00.wav,metal,2\n")
    with pytest.raises(ManifestError, match=r"row 2, column 'has_hole': must be 0 or 1; got '2'"):
        load_manifest(bad_bit)
    missing_video = manifest.parent / "missing_video.csv"
    missing_video.write_text("path,label,video\nclip_00.wav,metal,nowhere.mp4\n")
    with pytest.raises(ManifestError, match=r"column 'video': video file not found: 'nowhere.mp4'"):
        load_manifest(missing_video)


def test_train_on_a_manifest_end_to_end(manifest, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "ci_material_audio", "--data", f"manifest:{manifest}", "--epochs", "2", "--out", str(out),
                 "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["materials"] == ["metal", "wood"] and metrics["n_train"] + metrics["n_test"] == 3 * N_GROUPS
    assert metrics["config"]["data"]["source"] == "manifest" and metrics["n_test"] > 0
    assert torch.isfinite(torch.tensor(metrics["history"][-1]["train_loss"]))
    assert "held-out accuracy" in capsys.readouterr().out
    # the trained model on the manifest's clips, with no fine-tuning (clips of their own length: one at a time)
    report = tmp_path / "eval"
    assert main(["evaluate", "--checkpoint", str(out / "checkpoint.pt"), "--clips", str(manifest), "-o",
                 str(report)]) == 0
    evaluated = json.loads((report / "results.json").read_text())
    assert evaluated["n_clips"] == 3 * N_GROUPS and evaluated["duration_s"] is None
    assert 0.0 <= evaluated["report"]["accuracy"] <= 1.0 and evaluated["report"]["majority"] == 0.5
    assert (report / "confusion.png").is_file() and "Majority of these clips" in capsys.readouterr().out
    attributes = tmp_path / "attributes"
    assert main(["train", "ci_attributes_av", "--data", f"manifest:{manifest}", "--modality", "av", "--epochs", "1",
                 "--out", str(attributes), "--quiet"]) == 0
    assert json.loads((attributes / "metrics.json").read_text())["task"] == "attributes"
