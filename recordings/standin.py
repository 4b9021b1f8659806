"""Stand-in "real" videos: synthetic single-object clips rendered with another look, as a video manifest.

No real video with shape attributes (Physics 101) is available offline, so the silhouette transfer path (the
paper's Table 2: models trained on rendered silhouettes, evaluated on real videos whose silhouettes come from
background subtraction, with no fine-tuning) is exercised on stand-ins.  They differ from the training clips in
what a camera adds, not in the physics:

* the objects are drawn ``textured`` (each material's colour and procedural texture) where training saw masks;
* a seeded procedural backdrop (a blurred noise wall) wherever no geometry is, in place of the plain background;
* a moving camera: a smoothed random walk of the camera position (``camera_shake_m``, the standard deviation of
  its offset; default 3 mm, a tripod that is touched), so the background shifts under the subtractor;
* another light: the key light's intensity scaled and tinted (``key_light_scale``, ``light_color_srgb``);
* sensor noise (Gaussian, ``noise_std`` 8-bit levels, independent per frame) and H.264 compression;
* the audio through a recording chain (``chain``, default ``realistic``, :mod:`synth.sound.chain`).

Each clip also gets a clean plate (``plate.png``: the empty scene from the camera's rest position, with its own
noise), as a fixed camera records before an object enters; :class:`av_models.data.ManifestClips` primes the
background subtraction with it.  The clips come from a dataset recipe at a seed other than the training one
(:func:`build_standin_videos`), so no scene is shared with training.  Results on stand-ins are not results on
real video; they show that the path runs end to end and how much a change of look costs.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np

from synth.cache import atomic_write_bytes, temporary_sibling_dir

from .realdata import RealClip, write_manifest

__all__ = ["StandinLook", "build_standin_videos", "render_standin"]


@dataclasses.dataclass(frozen=True)
class StandinLook:
    """What the stand-in camera adds (see the module docstring).  Every draw is seeded by the clip's seed."""

    resolution: tuple[int, int] = (128, 128)
    fps: float = 30.0
    camera_shake_m: float = 0.003
    key_light_scale: float = 0.6
    light_color_srgb: tuple[float, float, float] = (1.0, 0.86, 0.7)
    noise_std: float = 4.0
    backdrop_contrast: float = 30.0
    chain: str | None = "realistic"

    def __post_init__(self) -> None:
        width, height = (int(v) for v in self.resolution)
        if width < 16 or height < 16 or width % 2 or height % 2:
            raise ValueError(f"stand-in 'resolution' must be even and at least 16x16; got {self.resolution!r}")
        for name in ("camera_shake_m", "noise_std", "backdrop_contrast"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"stand-in '{name}' must be a finite number >= 0; got {value!r}")
        if not (self.fps > 0 and self.key_light_scale > 0):
            raise ValueError(f"stand-in 'fps' and 'key_light_scale' must be > 0; got {self.fps!r}, "
                             f"{self.key_light_scale!r}")


def _backdrop(rng: np.random.Generator, width: int, height: int, contrast: float) -> np.ndarray:
    """A wall of blurred noise: soft blobs of brightness with a faint tint and fine grain, uint8 (height, width, 3)."""
    from scipy.ndimage import gaussian_filter

    blobs = gaussian_filter(rng.standard_normal((height, width)), sigma=max(height, width) / 24)
    blobs /= max(float(blobs.std()), 1e-12)
    tint = gaussian_filter(rng.standard_normal((height, width, 3)), sigma=(max(height, width) / 12,) * 2 + (0,))
    tint /= max(float(tint.std()), 1e-12)
    grain = rng.standard_normal((height, width))
    image = (np.array([150.0, 140.0, 120.0]) + contrast * (blobs[..., None] + 0.15 * tint)
             + 0.1 * contrast * grain[..., None])
    return np.clip(image, 0, 255).astype(np.uint8)


def _camera_offsets(rng: np.random.Generator, n_frames: int, shake_m: float) -> np.ndarray:
    """A smoothed random walk, rescaled so that the offsets' standard deviation per axis is ``shake_m``."""
    from scipy.ndimage import gaussian_filter1d

    if shake_m == 0 or n_frames < 2:
        return np.zeros((n_frames, 3))
    walk = gaussian_filter1d(np.cumsum(rng.standard_normal((n_frames, 3)), axis=0), sigma=2.0, axis=0)
    walk -= walk[0]
    scale = walk.std(axis=0)
    return walk * np.where(scale > 0, shake_m / np.maximum(scale, 1e-12), 0.0)


def _noisy(rng: np.random.Generator, frames: np.ndarray, std: float) -> np.ndarray:
    if std == 0:
        return frames
    return np.clip(frames + rng.normal(0.0, std, frames.shape), 0, 255).astype(np.uint8)


def render_standin(clip, look: StandinLook = StandinLook()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stand-in video of a synthetic clip: (frames (n, H, W, 3) uint8, plate (1, H, W, 3) uint8, audio)."""
    from synth.dataset.clip import render_clip_frames
    from synth.image.render import frame_times_s, render_frames
    from synth.sound.chain import apply_chain, load_chain_config

    width, height = (int(v) for v in look.resolution)
    rng = np.random.default_rng(np.random.SeedSequence([int(clip.seed), 7703]))
    backdrop = _backdrop(rng, width, height, look.backdrop_contrast)
    n_frames = len(frame_times_s(duration_s=clip.duration_s, fps=look.fps))
    offsets = _camera_offsets(rng, n_frames, look.camera_shake_m)
    light = dict(key_light_scale=look.key_light_scale, light_color_srgb=look.light_color_srgb, backdrop=backdrop)
    frames = render_clip_frames(clip, fps=look.fps, resolution=(height, width), appearance="textured",
                                camera_offsets_m=offsets, **light)
    sim = clip.simulation
    steps = len(sim.times_s)
    plate = render_frames(objects=[], static_meshes=[part.trimesh() for part in clip.framework.parts],
                          times_s=sim.times_s, positions_m=np.zeros((steps, 0, 3)), rotations=np.zeros((steps, 0, 3, 3)),
                          camera_position_m=clip.camera.position_m, camera_look_at_m=clip.camera.look_at_m,
                          fov_deg=clip.camera.fov_deg, duration_s=1.0 / look.fps, fps=look.fps,
                          resolution=(height, width), appearance="textured", **light)
    audio = np.asarray(clip.audio, dtype=np.float32)
    chain = load_chain_config(look.chain)
    if not chain.is_off:
        audio = apply_chain(audio, sample_rate_hz=clip.sample_rate_hz, config=chain, seed=int(clip.seed))[0]
    return _noisy(rng, frames, look.noise_std), _noisy(rng, plate, look.noise_std), audio


def build_standin_videos(out_dir: str | Path, *, dataset: str = "ci_single", n_clips: int = 40, seed: int = 1001,
                         look: StandinLook = StandinLook(), progress: bool = False,
                         materials: Sequence[str] | None = None) -> Path:
    """Write ``n_clips`` stand-in videos of ``dataset``'s single-object clips (dataset seed ``seed``) and a manifest.

    ``OUT/clips/clip_NNNNNN/`` holds ``video.mp4`` (H.264 + AAC), ``audio.wav`` (float32, the chained audio)
    and ``plate.png``; ``OUT/manifest.csv`` lists each clip with its material (``label``), its nine
    attributes (0/1), ``video``, ``background`` (the plate), ``group`` (the clip) and ``source``
    (``standin/<dataset>``).  Resumable: finished clip folders are kept.  Returns the manifest's path.

    Raises
    ------
    ValueError
        A dataset whose scenes hold more than one object, ``n_clips`` < 1.
    """
    import cv2
    from tqdm.auto import tqdm

    from synth.dataset.generate import clip_id, generate_clip, load_dataset_config
    from synth.image.video import write_video
    from synth.sound.audio import normalize_peak, write_wav

    if isinstance(n_clips, bool) or not isinstance(n_clips, int) or n_clips < 1:
        raise ValueError(f"'n_clips' must be an integer >= 1; got {n_clips!r}")
    config = load_dataset_config(dataset)
    if materials is not None:
        config = dataclasses.replace(config, materials=tuple(materials))
    out = Path(out_dir)
    (out / "clips").mkdir(parents=True, exist_ok=True)
    rows = []
    for index in tqdm(range(n_clips), desc="stand-in videos", disable=not progress):
        folder = out / "clips" / clip_id(index)
        names = ("video.mp4", "audio.wav", "plate.png", "labels.txt")
        clip = None
        if not all((folder / n).is_file() for n in names):
            clip = generate_clip(config, seed, index, video=False)
            if len(clip.objects) != 1:
                raise ValueError(f"dataset {dataset!r} clip {index} has {len(clip.objects)} objects; stand-ins are "
                                 f"single-object clips")
            frames, plate, audio = render_standin(clip, look)
            scratch = temporary_sibling_dir(folder)
            try:
                track, _ = normalize_peak(audio)
                write_video(scratch / "video.mp4", frames, fps=look.fps, audio=track,
                            sample_rate_hz=clip.sample_rate_hz)
                write_wav(scratch / "audio.wav", audio, clip.sample_rate_hz)
                ok, png = cv2.imencode(".png", cv2.cvtColor(plate[0], cv2.COLOR_RGB2BGR))
                if not ok:
                    raise RuntimeError(f"{folder}: OpenCV could not encode the plate")
                atomic_write_bytes(scratch / "plate.png", png.tobytes())
                obj = clip.objects[0]
                lines = [f"material={obj.material}"] + [f"{k}={int(bool(v))}" for k, v in obj.attributes.items()]
                atomic_write_bytes(scratch / "labels.txt", ("\n".join(lines) + "\n").encode())
                if folder.exists():
                    shutil.rmtree(folder)
                scratch.rename(folder)
            except BaseException:
                shutil.rmtree(scratch, ignore_errors=True)
                raise
        labels = dict(line.split("=", 1) for line in (folder / "labels.txt").read_text().split())
        material = labels.pop("material")
        rows.append(RealClip(path=folder / "audio.wav", label=material, group=folder.name,
                             extra={"video": str(folder / "video.mp4"), "background": str(folder / "plate.png"),
                                    "source": f"standin/{dataset}", **labels}))
    return write_manifest(out / "manifest.csv", rows)
