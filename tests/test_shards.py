"""WebDataset shards: `audible-shapes export DIR --format webdataset` and ShardClips / `train --data shards:DIR`.

A 200-clip folder of the tiny recipe is exported; the shards must give exactly the folder's samples (the same
tensors for every clip, the same split), the same bytes when exported again, and the same trained weights."""

from __future__ import annotations

import json

import pytest
import torch
import yaml

from av_models.data import ClipFolder, DataError, ShardClips
from experiments.cli import main
from experiments.train import TRAIN_CONFIG_DIR
from synth.dataset.shards import export_webdataset, read_shard_index
from synth.errors import ConfigError

N = 200
MATERIALS = ("steel", "wood", "polycarbonate", "ceramic")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from synth.dataset.generate import generate_dataset, load_dataset_config

    root = tmp_path_factory.mktemp("shards")
    folder = root / "clips"
    generate_dataset(load_dataset_config("tiny"), folder, n_clips=N, seed=4, workers=2, progress=False)
    out = root / "shards"
    assert main(["export", str(folder), "--format", "webdataset", "-o", str(out), "--shard-size", "64", "--quiet"]) == 0
    return folder, out


def _same(a: dict, b: dict) -> None:
    assert a["index"] == b["index"] and a["clip_id"] == b["clip_id"]
    for key in ("audio", "material", "attributes", "slot_mask"):
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("split", [None, "train", "test"])
def test_the_shards_give_the_folders_samples(exported, split):
    folder, out = exported
    options = dict(materials=MATERIALS, n_slots=3, split=split, test_fraction=0.2, duration_s=1.0)
    clips = ClipFolder(folder, **options)
    streamed = {s["index"]: s for s in ShardClips(out, **options)}
    assert len(ShardClips(out, **options)) == len(clips) == len(streamed)
    for k in range(len(clips)):
        sample = clips[k]
        _same(sample, streamed[sample["index"]])


def test_the_index_resumable_and_deterministic_export(exported, tmp_path):
    folder, out = exported
    index = read_shard_index(out)
    assert index["n_clips"] == N and [len(s["clips"]) for s in index["shards"]] == [64, 64, 64, 8]
    stamps = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.tar")}
    again = export_webdataset(folder, out, shard_size=64)  # every shard kept
    assert again["shards"] == index["shards"]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.tar")} == stamps
    other = export_webdataset(folder, tmp_path / "other", shard_size=64)  # another folder: the same bytes
    assert [s["sha256"] for s in other["shards"]] == [s["sha256"] for s in index["shards"]]
    resized = export_webdataset(folder, tmp_path / "other", shard_size=100)
    assert len(resized["shards"]) == 2 and sorted(p.name for p in (tmp_path / "other").glob("*.tar")) == [
        "shard-000000.tar", "shard-000001.tar"]


def test_workers_and_shard_shuffle_see_every_clip_once(exported):
    _, out = exported
    clips = ShardClips(out, materials=MATERIALS, n_slots=3, duration_s=1.0, shuffle=True, seed=3)
    loader = torch.utils.data.DataLoader(clips, batch_size=None, num_workers=2)
    indices = [int(s["index"]) for s in loader]
    assert sorted(indices) == list(range(N))
    first = clips.urls()
    clips.set_epoch(1)
    assert sorted(clips.urls()) == sorted(first) and clips.urls() != first


def test_training_on_the_shards_equals_training_on_the_folder(exported, tmp_path):
    folder, out = exported
    data = yaml.safe_load((TRAIN_CONFIG_DIR / "ci_material_audio.yaml").read_text())
    data["name"] = "shards_run"
    data["data"].update(n_slots=3, test_fraction=0.2, num_workers=2)
    data["optim"].update(epochs=1, batch_size=16)
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump(data))
    runs = {}
    for name, source in (("folder", str(folder)), ("shards", f"shards:{out}")):
        runs[name] = tmp_path / name
        assert main(["train", str(config), "--data", source, "--out", str(runs[name]), "--quiet"]) == 0
    metrics = {k: json.loads((v / "metrics.json").read_text()) for k, v in runs.items()}
    assert metrics["shards"]["config"]["data"]["source"] == "shards"
    assert metrics["shards"]["n_train"] == metrics["folder"]["n_train"] and metrics["shards"]["n_test"] > 0
    assert metrics["shards"]["accuracy"] == metrics["folder"]["accuracy"]
    assert metrics["shards"]["replica_weight_digests"] == metrics["folder"]["replica_weight_digests"]


def test_errors(exported, tmp_path):
    folder, out = exported
    with pytest.raises(ConfigError, match="not a webdataset export"):
        ShardClips(tmp_path)
    with pytest.raises(ConfigError, match="shard_size"):
        export_webdataset(folder, tmp_path / "x", shard_size=0)
    with pytest.raises(ConfigError, match="another folder"):
        export_webdataset(folder, folder)
    broken = tmp_path / "broken"
    export_webdataset(folder, broken, shard_size=100)
    (broken / "shard-000001.tar").unlink()
    with pytest.raises(DataError, match="shard-000001.tar is missing"):
        ShardClips(broken, materials=MATERIALS, n_slots=3)
    with pytest.raises(SystemExit, match="not a folder"):
        main(["export", str(tmp_path / "none"), "-o", str(tmp_path / "y")])
