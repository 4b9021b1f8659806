"""av_models.data: one sample convention for on-the-fly clips, generated folders and real clips.

One small folder (the ``tiny`` config: 1 s clips at 44.1 kHz, 64x64 video) is generated
once per module and shared; the other tests use hand-made manifests and WAV files.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import soundfile
import torch
from torch.utils.data import DataLoader

from av_models.data import (
    IGNORE_INDEX,
    SAMPLE_RATE_HZ,
    ClipFolder,
    DataError,
    OnTheFlyClips,
    RealClipDataset,
    frame_indices,
    prepare_audio,
    prepare_image,
    scene_split,
    slot_targets,
)
from av_models.losses import masked_attribute_loss, masked_material_loss
from synth.dataset.clip import ATTRIBUTE_NAMES
from synth.errors import ConfigError
from synth.dataset.generate import generate_dataset, load_dataset_config
from synth.materials import SOUND20K_MATERIALS

# The tiny config's small mode budget does not cover the audible band; that is not what is tested here.
pytestmark = pytest.mark.filterwarnings("ignore::synth.errors.ModeBudgetWarning")

SEED = 2  # clips 0, 1, 2, 3: one, one, three and one object(s)
N_CLIPS = 4
N_SLOTS = 3  # the tiny config drops at most three objects


@pytest.fixture(scope="module")
def tiny():
    # Only the categories whose shapes collide with their convex hull: the others (brick, deep
    # plate, tin can) need a VHACD decomposition, minutes per shape on two cores.
    return load_dataset_config("tiny", categories=["ball", "cylinder"])


@pytest.fixture(scope="module")
def folder(tiny, tmp_path_factory):
    """Clips 0..3 of the tiny config with video (frames.npz), generated once."""
    out = tmp_path_factory.mktemp("tiny_video")
    generate_dataset(tiny, out, n_clips=N_CLIPS, seed=SEED, video=True, progress=False)
    return out


def _by_index(samples):
    out = {}
    for sample in samples:
        assert sample["index"] not in out, f"clip {sample['index']} yielded twice"
        out[sample["index"]] = sample
    return out


def _assert_same_sample(a, b, keys):
    assert a["clip_id"] == b["clip_id"]
    for key in keys:
        assert a[key].dtype == b[key].dtype, key
        assert torch.equal(a[key], b[key]), f"{key} of clip {a['index']} differs"


def _attributes(value: bool = False, **overrides):
    return {name: overrides.get(name, value) for name in ATTRIBUTE_NAMES}


def _fake_manifest(root, records):
    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    return root


def _record(index, seed, *, materials=("wood",), has_video=False):
    return {"index": index, "id": f"clip_{index:06d}", "path": f"clip_{index:06d}", "seed": seed,
            "has_video": has_video, "n_objects": len(materials),
            "objects": [{"material": m, "attributes": _attributes()} for m in materials]}


# --- sources agree ------------------------------------------------------------------------


def test_on_the_fly_matches_folder_audio(tiny, folder):
    stream = OnTheFlyClips(tiny, seed=SEED, n_clips=N_CLIPS, modality="audio", n_slots=N_SLOTS)
    fly = _by_index(DataLoader(stream, batch_size=None, num_workers=2))
    stored = _by_index(ClipFolder(folder, modality="audio", n_slots=N_SLOTS))
    assert sorted(fly) == sorted(stored) == list(range(N_CLIPS))
    for i in range(N_CLIPS):
        _assert_same_sample(fly[i], stored[i], ("audio", "material", "attributes", "slot_mask"))
        assert "image" not in fly[i] and "image" not in stored[i]
        assert fly[i]["audio"].shape == (int(tiny.duration_s * SAMPLE_RATE_HZ),)


@pytest.mark.slow
def test_on_the_fly_matches_folder_video(tiny, folder):
    n = 3
    stream = OnTheFlyClips(tiny, seed=SEED, n_clips=n, modality="av", n_slots=N_SLOTS)
    # spawn: this process has rendered (the folder fixture), and OpenGL state does not survive fork
    fly = _by_index(DataLoader(stream, batch_size=None, num_workers=2, multiprocessing_context="spawn"))
    stored = _by_index(ClipFolder(folder, modality="av", n_slots=N_SLOTS))
    assert sorted(fly) == list(range(n))
    height, width = tiny.video_resolution
    for i in range(n):
        _assert_same_sample(fly[i], stored[i], ("audio", "image", "material", "attributes", "slot_mask"))
        image = stored[i]["image"]
        assert image.shape == (3, height, width) and image.dtype == torch.float32
        frames = np.load(folder / stored[i]["clip_id"] / "frames.npz")["frames"]
        expected = torch.from_numpy(frames[len(frames) // 2]).permute(2, 0, 1).float() / 255.0
        assert torch.equal(image, expected)


def test_forked_rendering_fails_fast(tiny, folder):
    if "fork" not in torch.multiprocessing.get_all_start_methods():
        pytest.skip("no fork() on this platform")
    assert "OpenGL" in sys.modules, "the folder fixture renders in this process"
    stream = OnTheFlyClips(tiny, seed=SEED, n_clips=1, modality="visual")
    loader = DataLoader(stream, batch_size=None, num_workers=1, multiprocessing_context="fork")
    with pytest.raises(DataError, match=r"forked from a process that had already loaded OpenGL.*'spawn'"):
        next(iter(loader))


def test_folder_batches_feed_the_masked_losses(folder):
    dataset = ClipFolder(folder, modality="av", n_slots=N_SLOTS, frames_per_clip=2)
    batch = next(iter(DataLoader(dataset, batch_size=2)))
    assert batch["audio"].shape == (2, SAMPLE_RATE_HZ)
    assert batch["image"].shape == (2, 2, 3, 64, 64)
    assert batch["material"].shape == (2, N_SLOTS) and batch["material"].dtype == torch.int64
    assert batch["attributes"].shape == (2, N_SLOTS, 9) and batch["slot_mask"].dtype == torch.bool
    assert batch["clip_id"] == ["clip_000000", "clip_000001"]
    n_classes = len(SOUND20K_MATERIALS)
    assert torch.isfinite(masked_material_loss(torch.zeros(2, N_SLOTS, n_classes), batch["material"], batch["slot_mask"]))
    assert torch.isfinite(masked_attribute_loss(torch.zeros(2, N_SLOTS, 9), batch["attributes"], batch["slot_mask"]))


def test_folder_slots_follow_labels(folder):
    records = {r["index"]: r for r in map(json.loads, (folder / "manifest.jsonl").read_text().splitlines())}
    assert sorted({len(r["objects"]) for r in records.values()}) == [1, N_SLOTS], "SEED should give 1- and 3-object clips"
    by_order = {s["index"]: s for s in ClipFolder(folder, n_slots=N_SLOTS)}
    for sample in ClipFolder(folder, n_slots=N_SLOTS, slot_order="sampling"):
        objects = records[sample["index"]]["objects"]
        n = len(objects)
        assert sample["slot_mask"].tolist() == [True] * n + [False] * (N_SLOTS - n)
        assert sample["material"][:n].tolist() == [SOUND20K_MATERIALS.index(o["material"]) for o in objects]
        assert (sample["material"][n:] == IGNORE_INDEX).all() and (sample["attributes"][n:] == 0).all()
        assert sample["attributes"][:n].tolist() == [[float(o["attributes"][a]) for a in ATTRIBUTE_NAMES]
                                                     for o in objects]
        # the default order: the labels' object_order (by first impact)
        order = records[sample["index"]]["object_order"]
        ordered = by_order[sample["index"]]
        assert ordered["material"][:n].tolist() == [sample["material"][i].item() for i in order]
        assert torch.equal(ordered["attributes"][:n], sample["attributes"][order])
        assert ordered["slot_mask"].tolist() == sample["slot_mask"].tolist()


def test_object_order_is_by_first_impact(folder):
    """labels.json's object_order sorts the objects by their first impact, and old labels get the same order."""
    from synth.dataset.clip import labels_object_order

    for record in map(json.loads, (folder / "manifest.jsonl").read_text().splitlines()):
        labels = json.loads((folder / record["path"] / "labels.json").read_text())
        order = labels["object_order"]
        assert order == record["object_order"] and sorted(order) == list(range(len(labels["objects"])))
        first = {}
        for event in labels["events"]:
            first.setdefault(event["body"], event["time_s"])
        times = [first.get(i, math.inf) for i in order]
        assert times == sorted(times), f"{record['path']}: {order} is not by first impact ({first})"
        del labels["object_order"]  # labels written before object_order existed
        assert list(labels_object_order(labels)) == order


# --- targets ------------------------------------------------------------------------------


def test_slot_targets_fewer_objects_than_slots():
    objects = [{"material": "wood", "attributes": _attributes(has_hole=True)},
               {"material": "steel", "attributes": _attributes(True)}]
    targets = slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=4)
    assert targets["slot_mask"].tolist() == [True, True, False, False]
    assert targets["material"].tolist() == [SOUND20K_MATERIALS.index("wood"), SOUND20K_MATERIALS.index("steel"),
                                            IGNORE_INDEX, IGNORE_INDEX]
    expected = torch.zeros(4, 9)
    expected[0, ATTRIBUTE_NAMES.index("has_hole")] = 1
    expected[1] = 1
    assert torch.equal(targets["attributes"], expected)
    empty = slot_targets([], materials=SOUND20K_MATERIALS, n_slots=2)
    assert not empty["slot_mask"].any() and (empty["material"] == IGNORE_INDEX).all()


def test_slot_targets_overflow():
    objects = [{"material": m, "attributes": _attributes()} for m in ("wood", "steel", "ceramic")]
    with pytest.raises(DataError, match=r"3 objects but n_slots=2.*overflow='truncate'"):
        slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=2)
    kept = slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=2, overflow="truncate")
    assert kept["slot_mask"].all()
    assert kept["material"].tolist() == [SOUND20K_MATERIALS.index("wood"), SOUND20K_MATERIALS.index("steel")]


def test_slot_targets_order():
    objects = [{"material": m, "attributes": _attributes()} for m in ("wood", "steel", "ceramic")]
    targets = slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=4, order=[2, 0, 1])
    assert targets["material"].tolist() == [SOUND20K_MATERIALS.index(m) for m in ("ceramic", "wood", "steel")] + [
        IGNORE_INDEX]
    kept = slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=1, overflow="truncate", order=[1, 2, 0])
    assert kept["material"].tolist() == [SOUND20K_MATERIALS.index("steel")]
    with pytest.raises(DataError, match=r"clip 3: object order \[0, 0, 1\] is not a permutation of its 3 objects"):
        slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=3, order=[0, 0, 1], where="clip 3")
    with pytest.raises(DataError, match="not a permutation"):
        slot_targets(objects, materials=SOUND20K_MATERIALS, n_slots=3, order=[0, 1])


def test_slot_targets_errors():
    with pytest.raises(DataError, match=r"clip 7: object 0 has material 'granite', which is not in materials"):
        slot_targets([{"material": "granite", "attributes": _attributes()}], materials=SOUND20K_MATERIALS,
                     n_slots=1, where="clip 7")
    with pytest.raises(DataError, match=r"lacks the shape attribute\(s\) \['has_hole'\]"):
        attributes = _attributes()
        del attributes["has_hole"]
        slot_targets([{"material": "wood", "attributes": attributes}], materials=SOUND20K_MATERIALS, n_slots=1)


# --- audio and images ---------------------------------------------------------------------


@pytest.mark.parametrize("rate", [8_000, 16_000, 22_050, 44_100, 48_000])
def test_resampling_length_and_pitch(rate):
    duration_s = 0.5
    t = np.arange(int(rate * duration_s)) / rate
    tone = (0.3 * np.sin(2 * np.pi * 1_000.0 * t)).astype(np.float32)
    audio = prepare_audio(tone, sample_rate_hz=rate)
    assert audio.dtype == torch.float32
    assert audio.shape == (math.ceil(len(tone) * SAMPLE_RATE_HZ / rate),) == (int(SAMPLE_RATE_HZ * duration_s),)
    spectrum = np.abs(np.fft.rfft(audio.numpy()))
    peak_hz = np.argmax(spectrum) * SAMPLE_RATE_HZ / len(audio)
    assert peak_hz == pytest.approx(1_000.0, abs=2.0), f"rate={rate}"


def test_peak_normalization():
    rng = np.random.default_rng(0)
    x = (rng.standard_normal(5_000) * 1e-3).astype(np.float32)
    audio = prepare_audio(x, sample_rate_hz=SAMPLE_RATE_HZ)
    assert audio.abs().max() == 1.0 and bool((audio.abs() <= 1.0).all())
    raw = prepare_audio(x, sample_rate_hz=SAMPLE_RATE_HZ, normalize="none")
    assert torch.equal(raw, torch.from_numpy(x))  # no resampling at 22,050 Hz, physical units kept
    silence = prepare_audio(np.zeros(44_100, np.float32), sample_rate_hz=44_100)
    assert silence.shape == (SAMPLE_RATE_HZ,) and not silence.any()


def test_crop_and_pad():
    x = np.arange(1, 1001, dtype=np.float32)
    cropped = prepare_audio(x, sample_rate_hz=SAMPLE_RATE_HZ, normalize="none", duration_s=200 / SAMPLE_RATE_HZ)
    assert torch.equal(cropped, torch.from_numpy(x[:200]))
    padded = prepare_audio(x, sample_rate_hz=SAMPLE_RATE_HZ, duration_s=1500 / SAMPLE_RATE_HZ)
    assert padded.shape == (1500,) and torch.equal(padded[:1000], torch.from_numpy(x / 1000)) and not padded[1000:].any()


def test_audio_errors():
    with pytest.raises(DataError, match="NaN or Inf"):
        prepare_audio(np.array([0.0, np.nan], np.float32), sample_rate_hz=SAMPLE_RATE_HZ)
    with pytest.raises(DataError, match=r"shape \(n,\).*got \(0,\)"):
        prepare_audio(np.zeros(0, np.float32), sample_rate_hz=SAMPLE_RATE_HZ)
    with pytest.raises(ValueError, match=r"'normalize' parameter of prepare_audio must be one of.*'rms'"):
        prepare_audio(np.ones(4, np.float32), sample_rate_hz=SAMPLE_RATE_HZ, normalize="rms")


def test_frames():
    assert frame_indices(30) == [15]
    assert frame_indices(30, 3) == [5, 15, 25]
    assert frame_indices(2, 4) == [0, 0, 1, 1]
    frames = np.arange(5 * 4 * 6 * 3, dtype=np.uint8).reshape(5, 4, 6, 3)
    image = prepare_image(frames)
    assert image.shape == (3, 4, 6) and torch.equal(image * 255, torch.from_numpy(frames[2]).permute(2, 0, 1).float())
    assert prepare_image(frames, frames_per_clip=1).shape == (1, 3, 4, 6)
    with pytest.raises(DataError, match=r"uint8 of shape \(n_frames, H, W, 3\)"):
        prepare_image(frames.astype(np.float32))


# --- splits -------------------------------------------------------------------------------


def test_split_by_scene_seed(tmp_path):
    rng = np.random.default_rng(1)
    seeds = rng.integers(2**31 - 1, size=2_000)
    records = [_record(i, int(seeds[i % len(seeds)])) for i in range(2 * len(seeds))]  # two clips per scene
    root = _fake_manifest(tmp_path / "many", records)
    train = ClipFolder(root, materials=("wood",), split="train")
    test = ClipFolder(root, materials=("wood",), split="test")
    train_seeds = {r["seed"] for r in train.records}
    test_seeds = {r["seed"] for r in test.records}
    assert not train_seeds & test_seeds
    assert len(train) + len(test) == len(records) == len(ClipFolder(root, materials=("wood",)))
    assert 0.03 < len(test_seeds) / len(set(seeds.tolist())) < 0.07
    assert [scene_split(s) for s in (0, 1, 2, 3)] == [scene_split(s) for s in (0, 1, 2, 3)]
    assert all(scene_split(s, test_fraction=0.0) == "train" for s in range(50))
    assert all(scene_split(s, test_fraction=1.0) == "test" for s in range(50))


def test_shuffle_is_a_deterministic_permutation(tiny):
    def order(epoch):
        return OnTheFlyClips(tiny, seed=SEED, n_clips=20, shuffle=True, epoch=epoch).order()

    assert sorted(order(0)) == list(range(20))
    assert order(1) == order(1) != order(2)
    assert OnTheFlyClips(tiny, seed=SEED, n_clips=5).order() == [0, 1, 2, 3, 4]


# --- real clips ---------------------------------------------------------------------------


def test_real_clip_dataset(tmp_path):
    rng = np.random.default_rng(2)
    files = [("a.wav", 48_000, 1, "wood", "v1"), ("b.wav", 16_000, 2, "metal", "v2"), ("c.wav", 22_050, 1, "wood", "")]
    lines = ["path,label,group"]
    for name, rate, channels, label, group in files:
        data = (0.1 * rng.standard_normal((rate // 2, channels))).astype(np.float32)
        soundfile.write(tmp_path / name, data, rate, subtype="FLOAT")
        lines.append(f"{name},{label},{group}")
    csv = tmp_path / "clips.csv"
    csv.write_text("\n".join(lines) + "\n")

    dataset = RealClipDataset(csv)
    assert dataset.labels == ("metal", "wood")
    samples = [dataset[k] for k in range(len(dataset))]
    assert [int(s["label"]) for s in samples] == [1, 0, 1]
    assert [s["group"] for s in samples] == ["v1", "v2", ""]
    assert [s["clip_id"] for s in samples] == ["a.wav", "b.wav", "c.wav"]
    for s in samples:
        assert s["audio"].shape == (SAMPLE_RATE_HZ // 2,) and s["audio"].abs().max() == 1.0

    given = RealClipDataset(csv, labels=["wood", "metal", "glass"], duration_s=0.25)
    batch = next(iter(DataLoader(given, batch_size=3)))
    assert batch["audio"].shape == (3, int(0.25 * SAMPLE_RATE_HZ)) and batch["label"].tolist() == [0, 1, 0]
    with pytest.raises(DataError, match=r"clips.csv, row 3: label 'metal' is not in labels \('wood',\)"):
        RealClipDataset(csv, labels=["wood"])


# --- errors -------------------------------------------------------------------------------


def test_folder_errors(tmp_path, folder):
    with pytest.raises(ConfigError, match="has no manifest.jsonl"):
        ClipFolder(tmp_path)
    audio_only = _fake_manifest(tmp_path / "audio_only", [_record(0, 11)])
    with pytest.raises(DataError, match=r"has no video .*modality='visual' needs frames.npz"):
        ClipFolder(audio_only, materials=("wood",), modality="visual")
    with pytest.raises(FileNotFoundError, match=r"clip 0 \(clip_000000\) lacks audio.wav"):
        ClipFolder(audio_only, materials=("wood",))[0]
    with pytest.raises(DataError, match=r"clip 0: material 'wood' is not in materials \('steel',\)"):
        ClipFolder(audio_only, materials=("steel",))
    crowded = _fake_manifest(tmp_path / "crowded", [_record(0, 11, materials=("wood",) * 3)])
    with pytest.raises(DataError, match="3 objects but n_slots=2"):
        ClipFolder(crowded, materials=("wood",), n_slots=2)
    assert len(ClipFolder(crowded, materials=("wood",), n_slots=2, overflow="truncate")) == 1
    with pytest.raises(ValueError, match=r"'split' parameter of ClipFolder must be one of .*'val'"):
        ClipFolder(folder, split="val")


def test_on_the_fly_errors(tiny):
    with pytest.raises(ValueError, match=r"'modality' parameter of OnTheFlyClips must be one of \('audio', 'visual', "
                                         r"'av'\); got 'video'"):
        OnTheFlyClips(tiny, seed=0, n_clips=2, modality="video")
    with pytest.raises(DataError, match=r"samples material\(s\) \['wood', 'polycarbonate', 'ceramic'\]"):
        OnTheFlyClips(tiny, seed=0, n_clips=2, materials=("steel",))
    with pytest.raises(ValueError, match="'n_clips' parameter of OnTheFlyClips must be an integer >= 1; got 0"):
        OnTheFlyClips(tiny, seed=0, n_clips=0)
    with pytest.raises(TypeError, match="DatasetConfig"):
        OnTheFlyClips("tiny", seed=0, n_clips=2)
    with pytest.raises(IndexError, match=r"clip index must be in \[0, 2\); got 2"):
        OnTheFlyClips(tiny, seed=0, n_clips=2).sample(2)


def test_on_the_fly_split_matches_the_folder_split(tiny, folder):
    from synth.dataset.generate import clip_spec

    seeds = {i: clip_spec(tiny, SEED, i)[1] for i in range(N_CLIPS)}
    for fraction in (0.3, 0.6):
        train = OnTheFlyClips(tiny, seed=SEED, n_clips=N_CLIPS, split="train", test_fraction=fraction)
        test = OnTheFlyClips(tiny, seed=SEED, n_clips=N_CLIPS, split="test", test_fraction=fraction)
        assert sorted(train.indices() + test.indices()) == list(range(N_CLIPS))
        assert not {seeds[i] for i in train.indices()} & {seeds[i] for i in test.indices()}
        stored = ClipFolder(folder, n_slots=N_SLOTS, split="test", test_fraction=fraction)
        assert [r["index"] for r in stored.records] == test.indices()
        assert len(test) == len(test.indices())
    with pytest.raises(ValueError, match="'split'"):
        OnTheFlyClips(tiny, seed=SEED, n_clips=4, split="validation")
