"""Fill the ``cached`` radiation tier's cache ahead of generation (``audible-shapes radiation build``).

A dataset target builds, for each of its first clips, the modal models the clip will use (the same scene
spec, physics and band as :func:`synth.dataset.generate.generate_clip`, so the reference solves and grid points
are the ones generation asks for) and their cached far fields; a shape target builds each (shape, material) at
its default size over the preset's whole band.  Entries already in the cache are kept: a stopped build resumes
where it was.  Workers share the disk cache; two that meet the same entry solve it alike and write it
atomically.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["ENGINES", "build_radiation_cache", "dataset_tasks", "shape_tasks"]

ENGINES = ("local", "ray")


def dataset_tasks(name_or_path: str, *, n_clips: int | None, seed: int, preset: str | None = None) -> list[dict]:
    from .generate import load_dataset_config

    config = load_dataset_config(name_or_path, **({"preset": preset} if preset else {}), transfer="cached")
    n = config.n_clips if n_clips is None else n_clips
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"n_clips must be an integer >= 1; got {n!r}")
    return [{"kind": "clip", "config": config.to_dict(), "seed": int(seed), "index": i} for i in range(n)]


def shape_tasks(shapes: Sequence[str], materials: Sequence[str] | None, *, preset: str = "default") -> list[dict]:
    from ..geometry.shapes import get_shape

    tasks = []
    for name in shapes:
        shape = get_shape(name)
        for material in (materials or shape.materials):
            if materials and material not in shape.materials:
                raise ConfigError(f"shape {name!r} is not made of {material!r}; it allows {sorted(shape.materials)}")
            tasks.append({"kind": "shape", "shape": name, "material": material, "preset": preset})
    if not tasks:
        raise ConfigError("no (shape, material) to build")
    return tasks


def _task_models(task: dict) -> list:
    if task["kind"] == "shape":
        import warnings

        from ..geometry.shapes import get_shape
        from ..geometry.tetmesh import tetrahedralize
        from ..presets import load_preset
        from ..sound.modal import modal_model

        preset = load_preset(task["preset"])
        shape = get_shape(task["shape"])
        tet = tetrahedralize(shape.mesh, backend=preset.tet_backend, resolution=preset.tet_resolution)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = modal_model(tet, task["material"], size_m=shape.default_size_m, max_freq_hz=preset.max_freq_hz,
                                mode_budget=preset.mode_budget, sample_rate_hz=preset.sample_rate_hz,
                                order=preset.tet_order)
        return [model] if model.n_modes else []
    from .clip import object_model, simulate_scene
    from .generate import DatasetConfig, clip_spec

    config = DatasetConfig(**task["config"]) if isinstance(task["config"], dict) else task["config"]
    scene, scene_seed = clip_spec(config, task["seed"], task["index"])
    simulated = simulate_scene(scene, seed=scene_seed)
    models = []
    for index, body in enumerate(simulated.bodies):
        if simulated.hits(index):
            model = object_model(scene, body, simulated.needed_band_hz(index))
            if model.n_modes:
                models.append(model)
    return models


def _run_task(task: dict, options: dict) -> dict:
    from ..sound.transfer_cache import cached_transfer

    t0 = time.perf_counter()
    solved = [0]
    n_modes = 0
    for model in _task_models(task):
        cached_transfer(model, progress=lambda done, total: solved.__setitem__(0, solved[0] + 1), **options)
        n_modes += model.n_modes
    return {"n_modes": n_modes, "grid_points_solved": solved[0], "seconds": time.perf_counter() - t0}


def build_radiation_cache(tasks: list[dict], *, workers: int = 1, engine: str = "local", progress: bool = True,
                          address: str | None = None, **options: Any) -> dict:
    """Run the tasks (from :func:`dataset_tasks` or :func:`shape_tasks`); returns the totals."""
    from tqdm import tqdm

    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {ENGINES}; got {engine!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"workers must be an integer >= 1; got {workers!r}")
    totals = {"tasks": len(tasks), "n_modes": 0, "grid_points_solved": 0}
    bar = tqdm(total=len(tasks), unit="task", desc="radiation build", disable=not progress, file=sys.stderr)
    t0 = time.perf_counter()

    def done(result: dict) -> None:
        totals["n_modes"] += result["n_modes"]
        totals["grid_points_solved"] += result["grid_points_solved"]
        bar.update(1)
        bar.set_postfix(solved=totals["grid_points_solved"])

    try:
        if engine == "ray":
            try:
                import ray
            except ImportError as exc:
                raise ConfigError("the Ray engine needs ray: pip install 'audible-shapes[ray]'") from exc
            started = not ray.is_initialized()
            if started:
                kwargs = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
                ray.init(log_to_driver=False, **kwargs)
            try:
                remote = ray.remote(num_cpus=1)(_run_task)
                pending = [remote.remote(task, options) for task in tasks]
                while pending:
                    ready, pending = ray.wait(pending, num_returns=1)
                    done(ray.get(ready[0]))
            finally:
                if started:
                    ray.shutdown()
        elif workers == 1:
            for task in tasks:
                done(_run_task(task, options))
        else:
            context = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
                for future in concurrent.futures.as_completed([pool.submit(_run_task, t, options) for t in tasks]):
                    done(future.result())
    finally:
        bar.close()
    totals["seconds"] = time.perf_counter() - t0
    return totals


def cache_directory() -> Path:
    from ..cache import cache_root

    return cache_root() / "transfer_cached"
