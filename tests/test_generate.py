"""Dataset generation: determinism across workers and engines, crash safety, class statistics."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiments.cli import main
from synth.errors import ConfigError
from synth.dataset.generate import clip_spec, generate_dataset, load_dataset_config, read_manifest

N = 12


def clip_bytes(folder: Path) -> dict[str, bytes]:
    return {f"{d.name}/{f.name}": f.read_bytes() for d in sorted(folder.glob("clip_*")) for f in sorted(d.iterdir())}


def run_cli(args, env):
    return subprocess.Popen([sys.executable, "-m", "experiments.cli", *args], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


@pytest.fixture(scope="module")
def interrupted_then_resumed(tmp_path_factory):
    """Generate with 2 workers and a cold cache, kill -9 the run mid-way, then resume it."""
    root = tmp_path_factory.mktemp("gen")
    out = root / "resumed"
    env = {**os.environ, "AUDIBLE_SHAPES_CACHE": str(root / "cold-cache")}
    proc = run_cli(["generate", "tiny", "--n", str(N), "-o", str(out), "--workers", "2"], env)
    deadline = time.time() + 600
    done_at_kill = 0
    while time.time() < deadline and proc.poll() is None:
        manifest = out / "manifest.jsonl"
        done_at_kill = len(manifest.read_text().splitlines()) if manifest.is_file() else 0
        if done_at_kill >= 3:
            break
        time.sleep(0.2)
    assert proc.poll() is None, f"generation ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 3 <= done_at_kill < N
    resumed = run_cli(["generate", "tiny", "--n", str(N), "-o", str(out), "--workers", "2", "--resume"], env)
    assert resumed.wait(timeout=900) == 0, resumed.stderr.read().decode()[-3000:]
    return out, done_at_kill


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "one-worker"
    generate_dataset(load_dataset_config("tiny"), out, n_clips=N, seed=0, workers=1, progress=False)
    return out


@pytest.mark.slow
def test_resume_after_kill_matches_an_uninterrupted_one_worker_run(interrupted_then_resumed, uninterrupted):
    resumed, _ = interrupted_then_resumed
    records = read_manifest(resumed)
    assert [r["index"] for r in records] == list(range(N))
    assert not list(resumed.glob(".*")), "temporary folders left behind"
    assert clip_bytes(resumed) == clip_bytes(uninterrupted)
    lines = (resumed / "manifest.jsonl").read_text().splitlines()
    assert len(lines) == len(set(lines)) == N
    assert (resumed / "manifest.jsonl").read_bytes() == (uninterrupted / "manifest.jsonl").read_bytes()


@pytest.mark.slow
def test_ray_engine_gives_the_same_clips(tmp_path, uninterrupted):
    out = tmp_path / "ray"
    assert main(["generate", "tiny", "--n", str(N), "-o", str(out), "--engine", "ray", "--workers", "2"]) == 0
    assert clip_bytes(out) == clip_bytes(uninterrupted)


@pytest.mark.slow
def test_summary_and_labels(uninterrupted):
    stats = json.loads((uninterrupted / "summary.json").read_text())
    assert stats["n_clips"] == N and sum(stats["materials"].values()) == stats["n_objects"]
    assert set(stats["materials"]) <= {"steel", "wood", "polycarbonate", "ceramic"}
    assert (uninterrupted / "summary.png").stat().st_size > 1000
    labels = json.loads((uninterrupted / "clip_000000" / "labels.json").read_text())
    assert labels["objects"] and "attributes" in labels["objects"][0] and "events" in labels


def test_clip_spec_is_a_pure_function_of_config_seed_index():
    config = load_dataset_config("tiny")
    a = [clip_spec(config, 7, i) for i in range(6)]
    b = [clip_spec(config, 7, i) for i in reversed(range(6))][::-1]
    assert [(s.name, seed) for s, seed in a] == [(s.name, seed) for s, seed in b]
    assert len({seed for _, seed in a}) == 6
    assert [seed for _, seed in a] != [seed for _, seed in (clip_spec(config, 8, i) for i in range(6))]


@pytest.mark.parametrize("recipe", ["sound20k", "small"])
def test_recipe_balances_materials(recipe):
    """500 sampled scene specs: every material within [2/3, 3/2] of the uniform share of objects (paper Fig. 5d)."""
    import collections

    from synth.physics.scenes import resolve_objects

    config = load_dataset_config(recipe)
    counts = collections.Counter()
    for index in range(500):
        scene, scene_seed = clip_spec(config, 0, index)
        counts.update(o.material.name for o in resolve_objects(scene, seed=scene_seed))
    uniform = sum(counts.values()) / len(config.materials)
    assert set(counts) == set(config.materials)
    shares = {m: round(counts[m] / uniform, 3) for m in config.materials}
    assert all(2 / 3 <= v <= 3 / 2 for v in shares.values()), shares


def test_config_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nn_clips: 3\nscenarios: [nowhere]\n")
    with pytest.raises(ConfigError, match=r"unknown scenario\(s\) \['nowhere'\]"):
        load_dataset_config(bad)
    bad.write_text("name: bad\nclips: 3\n")
    with pytest.raises(ConfigError, match="unknown key 'bad.clips'"):
        load_dataset_config(bad)
    with pytest.raises(ConfigError, match="neither a file nor bundled"):
        load_dataset_config("no-such-dataset")


@pytest.mark.slow
def test_refuses_to_mix_runs(uninterrupted):
    config = load_dataset_config("tiny")
    with pytest.raises(ConfigError, match="already holds clips"):
        generate_dataset(config, uninterrupted, n_clips=N, seed=0, progress=False)
    with pytest.raises(ConfigError, match="another config, seed"):
        generate_dataset(config, uninterrupted, n_clips=N, seed=1, resume=True, progress=False)



def test_written_clips_are_readable_by_others_as_the_umask_allows(tmp_path):
    """mkstemp/mkdtemp make owner-only files and folders; a renamed clip must not keep that (shared datasets)."""
    import dataclasses
    import stat

    old = os.umask(0o022)
    try:
        config = dataclasses.replace(load_dataset_config("tiny"), video_resolution=(32, 32))
        generate_dataset(config, tmp_path / "data", n_clips=1, seed=0, video=True, progress=False)
    finally:
        os.umask(old)
    paths = list((tmp_path / "data").rglob("*"))
    assert any(p.name == "video.mp4" for p in paths) and any(p.name == "audio.wav" for p in paths)
    for path in paths:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o755 if path.is_dir() else 0o644), (path, oct(mode))
