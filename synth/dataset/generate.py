"""Sound-20K-style dataset generation, locally or on Ray (paper section 5).

A dataset config (``configs/datasets/*.yaml``) names the scenarios, the materials
and the clip settings.  Clip ``i`` is a pure function of ``(config, seed, i)``
(:func:`clip_spec`): its scenario and its scene seed come from
``SeedSequence([seed, i])``, so the same clip comes out whatever the worker count,
the engine or how often the run was resumed.

On disk (``DIR``)::

    DIR/clip_000000/audio.wav      float32 WAV, sound pressure (unnormalized)
    DIR/clip_000000/labels.json    objects (material, category, attributes, ...), events, settings
                                   and object_order: the objects by first impact (the slot order)
    DIR/clip_000000/video.mp4      with --video: H.264 + AAC
    DIR/clip_000000/frames.npz     with --video: the raw frames (uint8), lossless, for training
    DIR/manifest.jsonl             one line per complete clip, sorted by index at the end of a run
    DIR/config.yaml                the resolved config and seed
    DIR/summary.json, DIR/summary.png   class statistics (like the paper's Figure 5)

Crash safety: each clip is written into a temporary folder and renamed when
complete; the manifest only lists complete clips; ``resume=True`` removes
leftovers, adopts complete clips missing from the manifest, and generates the rest.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import shutil
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from ..cache import atomic_write, atomic_write_bytes, save_npz_reproducible
from ..config import CONFIG_DIR, bundled_config_path, check_range, from_mapping, load_yaml
from ..errors import ConfigError
from ..materials import SOUND20K_MATERIALS, get_material
from ..presets import KNOBS, SCENE_KNOBS, FidelityPreset, load_preset
from ..physics.scenes import SceneConfig, check_balance, load_scene, scenario_names

__all__ = [
    "DatasetConfig",
    "load_dataset_config",
    "dataset_scenarios",
    "clip_spec",
    "clip_id",
    "generate_clip",
    "plan_generated_clip",
    "finish_generated_clip",
    "clip_record",
    "generate_dataset",
    "read_manifest",
    "summarize",
    "DATASET_DIR",
]

DATASET_DIR = CONFIG_DIR / "datasets"
MANIFEST = "manifest.jsonl"


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """How to generate a dataset.

    ``scenarios`` is a list of scenario names or ``'all'`` (every bundled scenario that samples
    its objects); ``materials`` restricts sampled materials (default: the seven of Sound-20K).
    """

    name: str
    n_clips: int = 100
    scenarios: Any = "all"
    materials: tuple[str, ...] = SOUND20K_MATERIALS
    categories: tuple[str, ...] | None = None
    #: how sampled objects are drawn (synth.physics.scenes.SampleConfig.balance): 'shapes' (each shape equally
    #: likely to lead a scene, today's) or 'materials' (each material equally likely)
    balance: str = "shapes"
    duration_s: float = 3.0
    video: bool = False
    appearance: str = "textureless"
    # fidelity knobs (synth.presets): None takes the preset's value
    preset: str = "default"
    sample_rate_hz: int | None = None
    transfer: str | None = None
    video_fps: float | None = None
    video_resolution: tuple[int, int] | None = None
    tet_backend: str | None = None
    tet_resolution: float | None = None
    tet_order: int | None = None
    mode_budget: int | None = None
    max_freq_hz: float | None = None
    band_rule: str | None = None
    time_step_s: float | None = None
    hull_max_vertices: int | None = None
    description: str = ""
    # variety levers (None: off): synth.physics.strike.StrikeConfig, synth.materials.MaterialVariation
    strike: Any = None
    material_variation: Any = None
    #: A recording chain (``configs/chains/NAME.yaml`` or a path) applied to each clip after synthesis, its draws
    #: in the clip's labels (``chain``); None (or ``off``): dry clips.
    chain: str | None = None

    def __post_init__(self) -> None:
        owner = f"DatasetConfig '{self.name}'"
        from ..materials import material_variation_from_value
        from ..physics.strike import strike_from_value

        object.__setattr__(self, "strike", strike_from_value(self.strike, path=f"{self.name}.strike"))
        object.__setattr__(self, "material_variation", material_variation_from_value(
            self.material_variation, path=f"{self.name}.material_variation"))
        if not (isinstance(self.n_clips, int) and self.n_clips >= 1):
            raise ConfigError(f"'n_clips' of {owner} must be an integer >= 1; got {self.n_clips!r}")
        if self.scenarios != "all":
            if isinstance(self.scenarios, str) or not self.scenarios:
                raise ConfigError(f"'scenarios' of {owner} must be 'all' or a non-empty list; got {self.scenarios!r}")
            known = set(scenario_names())
            unknown = [s for s in self.scenarios if s not in known]
            if unknown:
                raise ConfigError(f"'scenarios' of {owner}: unknown scenario(s) {unknown}; known: {sorted(known)}")
            object.__setattr__(self, "scenarios", tuple(self.scenarios))
        if self.categories is not None:
            object.__setattr__(self, "categories", tuple(self.categories))
        check_balance(owner, self.balance)
        materials = tuple(self.materials)
        for m in materials:
            get_material(m)
        object.__setattr__(self, "materials", materials)
        object.__setattr__(self, "duration_s", check_range(owner, "duration_s", self.duration_s, low=0.0, high=600.0, low_inclusive=False))
        if self.appearance not in ("textured", "textureless", "silhouette"):
            raise ConfigError(f"'appearance' of {owner} must be textured, textureless or silhouette; got {self.appearance!r}")
        given = {k: getattr(self, k) for k in KNOBS if getattr(self, k) is not None}
        try:
            fidelity = load_preset(self.preset).replace(**given)  # validates the knobs
        except ConfigError as exc:
            raise ConfigError(f"{owner}: {exc}") from None
        for knob in KNOBS:
            object.__setattr__(self, knob, getattr(fidelity, knob))
        object.__setattr__(self, "preset", fidelity.name)
        from ..sound.chain import checked_chain_name

        object.__setattr__(self, "chain", checked_chain_name(self.chain, owner=owner))

    def fidelity(self) -> FidelityPreset:
        """The knob values this dataset generates with (its preset with the dataset's overrides)."""
        return load_preset(self.preset).replace(**{k: getattr(self, k) for k in KNOBS})

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["materials"] = list(self.materials)
        if self.categories is not None:
            d["categories"] = list(self.categories)
        d["video_resolution"] = list(self.video_resolution)
        if d["scenarios"] != "all":
            d["scenarios"] = list(d["scenarios"])
        for lever in ("strike", "material_variation"):  # absent when off: config.yaml stays today's
            if getattr(self, lever) is None:
                del d[lever]
            else:
                d[lever] = getattr(self, lever).to_json()
        if self.balance == "shapes":
            del d["balance"]
        if d["chain"] is None:  # folders generated before the chain existed resume with the same config
            del d["chain"]
        return d


def load_dataset_config(name_or_path: str | Path, **overrides) -> DatasetConfig:
    """A dataset config by path or bundled name (``configs/datasets/NAME.yaml``), with overrides.

    ``preset=`` replaces every fidelity knob of the file by that preset's; single knobs given as
    overrides still apply over it.
    """
    path = bundled_config_path(name_or_path, DATASET_DIR, "dataset config")
    data = load_yaml(path) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a dataset config must be a mapping")
    if overrides.get("preset") is not None:  # a preset named here replaces every knob of the file
        data = {k: v for k, v in data.items() if k not in KNOBS}
    data = {**data, **{k: v for k, v in overrides.items() if v is not None}}
    extra = {} if "name" in data else {"name": path.stem}
    return from_mapping(DatasetConfig, data, path=path.stem, extra=extra)


def dataset_scenarios(config: DatasetConfig) -> tuple[str, ...]:
    if config.scenarios != "all":
        return tuple(config.scenarios)
    return tuple(n for n in scenario_names() if load_scene(n).sample is not None)


def clip_spec(config: DatasetConfig, seed: int, index: int) -> tuple[SceneConfig, int]:
    """The scene and scene seed of clip ``index``: a pure function of (config, seed, index)."""
    if not (isinstance(index, (int, np.integer)) and 0 <= index):
        raise ConfigError(f"clip index must be a non-negative integer; got {index!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))
    names = dataset_scenarios(config)
    scene = load_scene(names[int(rng.integers(len(names)))])
    changes: dict[str, Any] = dict(duration_s=config.duration_s, preset=config.preset,
                                   **{k: getattr(config, k) for k in SCENE_KNOBS})
    if scene.sample is not None:
        changes["sample"] = dataclasses.replace(scene.sample, materials=config.materials,
                                                categories=config.categories or scene.sample.categories,
                                                **({"balance": config.balance} if config.balance != "shapes" else {}))
    changes.update({lever: getattr(config, lever) for lever in ("strike", "material_variation")
                    if getattr(config, lever) is not None})
    return dataclasses.replace(scene, **changes), int(rng.integers(2**31 - 1))


def generate_clip(config: DatasetConfig, seed: int, index: int, *, video: bool | None = None):
    """Synthesize clip ``index`` (with frames when ``video``; default: the config's).

    The sound is :func:`synth.dataset.clip.synthesize_clip` of the clip's scene, with the config's recording
    chain: the same as :func:`plan_generated_clip`, each object's sound in NumPy and :func:`finish_generated_clip`
    (the batched torch path, ``av_models.batched_synthesis``, does the middle step for many clips at once)."""
    from .clip import synthesize_clip

    scene, scene_seed = clip_spec(config, seed, index)
    clip = _with_chain(config, synthesize_clip(scene, seed=scene_seed))
    if config.video if video is None else video:
        clip = clip.with_frames(fps=config.video_fps, resolution=config.video_resolution, appearance=config.appearance)
    return clip


def plan_generated_clip(config: DatasetConfig, seed: int, index: int):
    """Clip ``index`` up to its sound (:func:`synth.dataset.clip.plan_clip` of its scene and scene seed)."""
    from .clip import plan_clip

    scene, scene_seed = clip_spec(config, seed, index)
    return plan_clip(scene, seed=scene_seed)


def finish_generated_clip(config: DatasetConfig, plan, object_samples):
    """The audio-only clip of ``plan`` given its objects' samples, with the config's recording chain."""
    from .clip import finish_clip

    return _with_chain(config, finish_clip(plan, object_samples))


def _with_chain(config: DatasetConfig, clip):
    """``clip`` through the config's recording chain (if any), seeded by the clip's scene seed."""
    if config.chain is None:
        return clip
    from ..sound.chain import apply_chain

    audio, drawn = apply_chain(clip.audio, sample_rate_hz=clip.sample_rate_hz, config=config.chain, seed=clip.seed)
    return dataclasses.replace(clip, audio=audio, chain=drawn)


def clip_id(index: int) -> str:
    return f"clip_{index:06d}"


#: Per-object band fields of the labels that the manifest repeats (summary.json counts the band cuts).
_BAND_FIELDS = ("n_impacts", "n_modes", "needed_band_hz", "modes_reach_hz", "band_cut")


def clip_record(clip, index: int) -> dict:
    """The manifest line of a clip."""
    return {
        "index": index,
        "id": clip_id(index),
        "path": clip_id(index),
        "scenario": clip.scenario,
        "seed": clip.seed,
        "duration_s": clip.duration_s,
        "sample_rate_hz": clip.sample_rate_hz,
        "has_video": clip.frames is not None,
        "n_objects": len(clip.objects),
        "n_impacts": len(clip.events),
        "object_order": list(clip.object_order),
        "objects": [{"material": o.material, "category": o.category, "super_category": o.super_category,
                     "shape": o.shape, "size_class": o.size_class, "attributes": o.attributes,
                     **{k: getattr(o, k) for k in _BAND_FIELDS},
                     **({} if o.material_params is None else {"material_params": o.material_params})}
                    for o in clip.objects],
        **_strike_record(clip.variety.get("strike")),
        **({"chain": clip.chain["chain"]} if clip.chain is not None else {}),
    }


def _strike_record(strike: dict | None) -> dict:
    """The manifest's ``strike`` entry (the clip's drawn striker, hardness, transient level, double hits), if on."""
    if strike is None:
        return {}
    return {"strike": {k: strike[k] for k in ("striker", "hardness", "transient", "transient_level_db", "n_double_hits")}}


def _write_one(config_dict: dict, seed: int, index: int, out_dir: str, video: bool) -> dict:
    """Worker entry point (also the Ray task): generate and write one clip, return its manifest record."""
    import tempfile

    from .clip import write_clip

    config = DatasetConfig(**config_dict)
    clip = generate_clip(config, seed, index, video=video)
    out = Path(out_dir) / clip_id(index)
    extra = {}
    scratch = None
    try:
        if video:
            from ..sound.audio import normalize_peak
            from ..image.video import write_video

            scratch = Path(tempfile.mkdtemp(prefix=f".{out.name}.media.", dir=out_dir))
            audio, _ = normalize_peak(clip.audio)
            extra["video.mp4"] = write_video(scratch / "video.mp4", clip.frames, fps=config.video_fps, audio=audio,
                                             sample_rate_hz=clip.sample_rate_hz)
            save_npz_reproducible(scratch / "frames.npz", frames=clip.frames)
            extra["frames.npz"] = scratch / "frames.npz"
        write_clip(clip, out, extra_files=extra)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
    return clip_record(clip, index)


def read_manifest(out_dir: str | Path) -> list[dict]:
    """Manifest records of a generated folder (complete clips only), sorted by index."""
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        raise ConfigError(f"{out_dir} has no {MANIFEST}: not a generated dataset folder")
    records = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}:{n}: invalid JSON ({exc})") from None
        records[int(record["index"])] = record
    return [records[i] for i in sorted(records)]


def _complete(folder: Path) -> bool:
    return (folder / "labels.json").is_file() and (folder / "audio.wav").is_file()


def _prepare_resume(out: Path, n: int) -> dict[int, dict]:
    """Clean leftovers, return records of complete clips (adopting those missing from the manifest)."""
    for leftover in out.glob(".clip_*"):
        shutil.rmtree(leftover, ignore_errors=True) if leftover.is_dir() else leftover.unlink()
    records: dict[int, dict] = {}
    manifest = out / MANIFEST
    if manifest.is_file():
        for line in manifest.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line from a kill: that clip is re-adopted below
            if _complete(out / record["path"]):
                records[int(record["index"])] = record
    for folder in out.glob("clip_*"):
        index = int(folder.name.split("_")[1])
        if index not in records and index < n and _complete(folder):
            labels = json.loads((folder / "labels.json").read_text())
            records[index] = _record_from_labels(labels, index, (folder / "video.mp4").is_file())
    return records


def _record_from_labels(labels: dict, index: int, has_video: bool) -> dict:
    from .clip import labels_object_order

    return {
        "index": index, "id": clip_id(index), "path": clip_id(index), "scenario": labels["scenario"],
        "seed": labels["seed"], "duration_s": labels["duration_s"], "sample_rate_hz": labels["sample_rate_hz"],
        "has_video": has_video, "n_objects": len(labels["objects"]), "n_impacts": len(labels["events"]),
        "object_order": list(labels_object_order(labels)),
        "objects": [{k: o[k] for k in ("material", "category", "super_category", "shape", "size_class", "attributes",
                                       *(f for f in _BAND_FIELDS if f in o), *(["material_params"] if "material_params" in o else []))}
                    for o in labels["objects"]],
        **_strike_record(labels.get("strike")),
        **({"chain": labels["chain"]["chain"]} if labels.get("chain") else {}),
    }


def _run_local(tasks, config_dict, seed, out, video, workers, on_done):
    if workers <= 1:
        for index in tasks:
            on_done(_write_one(config_dict, seed, index, str(out), video))
        return
    # audio only: forked workers start with this process's imports (about 1.5 s a worker otherwise); rendering
    # needs spawned ones (EGL / OSMesa state does not survive fork())
    context = multiprocessing.get_context("spawn" if video else "fork")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(_write_one, config_dict, seed, i, str(out), video) for i in tasks]
        for future in concurrent.futures.as_completed(futures):
            on_done(future.result())


def _run_ray(tasks, config_dict, seed, out, video, workers, on_done, address):
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("the Ray engine needs ray: pip install 'audible-shapes[ray]'") from exc
    started = False
    if not ray.is_initialized():
        kwargs = {"address": address} if address else {"num_cpus": max(1, workers), "include_dashboard": False}
        ray.init(log_to_driver=False, **kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_write_one)
        pending = [remote.remote(config_dict, seed, i, str(out), video) for i in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_done(ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()


def generate_dataset(
    config: DatasetConfig,
    out_dir: str | Path,
    *,
    n_clips: int | None = None,
    seed: int = 0,
    workers: int = 1,
    engine: str = "local",
    video: bool | None = None,
    resume: bool = False,
    address: str | None = None,
    progress: bool = True,
) -> list[dict]:
    """Generate clips ``0 .. n-1`` into ``out_dir``; returns the manifest records (sorted)."""
    from tqdm import tqdm

    n = config.n_clips if n_clips is None else int(n_clips)
    if n < 1:
        raise ConfigError(f"n_clips must be >= 1; got {n}")
    if engine not in ("local", "ray"):
        raise ConfigError(f"engine must be 'local' or 'ray'; got {engine!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"workers must be an integer >= 1; got {workers!r}")
    video = config.video if video is None else bool(video)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config_text = yaml.safe_dump({"config": config.to_dict(), "seed": int(seed), "video": video}, sort_keys=True)
    config_path = out / "config.yaml"
    if config_path.is_file():
        old = yaml.safe_load(config_path.read_text()) or {}
        same = ({**old.get("config", {}), "n_clips": 0} == {**config.to_dict(), "n_clips": 0}
                and old.get("seed") == int(seed) and old.get("video") == video)
        if not same:
            raise ConfigError(f"{out} holds a dataset made with another config, seed or video setting; use another folder")
    if any(out.glob("clip_*")) and not resume:
        raise ConfigError(f"{out} already holds clips; pass resume=True (--resume) to finish or extend it")
    atomic_write_bytes(config_path, config_text.encode())
    records = _prepare_resume(out, n) if resume else {}
    manifest = out / MANIFEST
    atomic_write_bytes(manifest, "".join(json.dumps(records[i]) + "\n" for i in sorted(records)).encode())
    tasks = [i for i in range(n) if i not in records]
    config_dict = config.to_dict()
    bar = tqdm(total=n, initial=n - len(tasks), unit="clip", desc=f"generate {config.name}", disable=not progress,
               dynamic_ncols=True)
    with manifest.open("a") as handle:
        def on_done(record: dict) -> None:
            handle.write(json.dumps(record) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
            records[int(record["index"])] = record
            bar.update(1)

        if engine == "local":
            _run_local(tasks, config_dict, seed, out, video, workers, on_done)
        else:
            _run_ray(tasks, config_dict, seed, out, video, workers, on_done, address)
    bar.close()
    ordered = [records[i] for i in sorted(records)]
    atomic_write_bytes(manifest, "".join(json.dumps(r) + "\n" for r in ordered).encode())
    summarize(ordered, out)
    return ordered


def summarize(records: Sequence[Mapping], out_dir: str | Path | None = None) -> dict:
    """Class statistics over objects (materials, categories, super-categories, attributes) and scenarios.

    Writes ``summary.json`` and ``summary.png`` (four bar charts, like the paper's Figure 5) into ``out_dir``.
    """
    objects = [o for r in records for o in r["objects"]]
    stats = {
        "n_clips": len(records),
        "n_objects": len(objects),
        "materials": dict(sorted(collections.Counter(o["material"] for o in objects).items())),
        "categories": dict(sorted(collections.Counter(o["category"] for o in objects).items())),
        "super_categories": dict(sorted(collections.Counter(o["super_category"] for o in objects).items())),
        "attributes": {a: int(sum(o["attributes"][a] for o in objects)) for a in (objects[0]["attributes"] if objects else {})},
        "scenarios": dict(sorted(collections.Counter(r["scenario"] for r in records).items())),
        "objects_per_clip": dict(sorted(collections.Counter(str(r["n_objects"]) for r in records).items())),
    }
    sounding = [o for o in objects if o.get("n_impacts")]
    if sounding and all("band_cut" in o for o in sounding):
        cut = [o for o in sounding if o["band_cut"]]
        stats["band"] = {
            "objects_hit": len(sounding),
            "objects_band_cut": len(cut),
            "clips_band_cut": sum(any(o.get("band_cut") for o in r["objects"]) for r in records),
            "lowest_reach_when_cut_hz": min((o["modes_reach_hz"] for o in cut), default=None),
            "needed_band_hz_median": float(np.median([o["needed_band_hz"] for o in sounding])),
            "modes_median": float(np.median([o["n_modes"] for o in sounding])),
            "modes_max": int(max(o["n_modes"] for o in sounding)),
        }
    if out_dir is not None:
        out = Path(out_dir)
        atomic_write_bytes(out / "summary.json", json.dumps(stats, indent=1).encode())
        _plot_summary(stats, out / "summary.png")
    return stats


def _plot_summary(stats: dict, path: Path) -> None:
    # a bare Figure (Agg canvas): neither pyplot's import (a second of every run) nor a global backend change
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 8))
    axes = fig.subplots(2, 2)
    panels = [("categories", "(a) categories"), ("super_categories", "(b) super-categories"),
              ("attributes", "(c) shape attributes"), ("materials", "(d) materials")]
    for ax, (key, title) in zip(axes.ravel(), panels):
        items = stats[key]
        ax.bar(range(len(items)), list(items.values()), color="#4C72B0")
        ax.set_xticks(range(len(items)))
        ax.set_xticklabels(list(items), rotation=60, ha="right", fontsize=8)
        ax.set_title(title)
        ax.set_ylabel("objects")
    fig.suptitle(f"{stats['n_clips']} clips, {stats['n_objects']} objects")
    fig.tight_layout()
    with atomic_write(path, ".tmp.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
