"""Clip sources to tensors: on-the-fly synthesis, generated folders and real recordings.

This module is the one place where clips become tensors; all three sources go
through the same helpers (:func:`prepare_audio`, :func:`prepare_image`,
:func:`slot_targets`), so one clip gives the same sample whichever source it
comes from.

* :class:`OnTheFlyClips` -- an ``IterableDataset`` that synthesizes clips inside
  the DataLoader workers with :func:`synth.dataset.generate.generate_clip`;
* :class:`ClipFolder` -- a ``Dataset`` over a folder made by
  :func:`synth.dataset.generate.generate_dataset` (its ``manifest.jsonl``), with a
  train/test split by scene seed;
* :class:`RealClipDataset` -- a ``Dataset`` over a real-clip CSV manifest
  (:func:`recordings.realdata.load_manifest`).

Sample conventions (:class:`ClipSample`)
----------------------------------------
Every sample is a dict; PyTorch's default collate stacks it into a batch.

``audio`` : float32 tensor of shape (n_samples,), 22,050 Hz
    The rate SoundNet-8 was trained at (:data:`av_models.soundnet.SAMPLE_RATE_HZ`).
    Mono (channels averaged), resampled from the clip's rate with
    ``torchaudio.functional.resample`` and the settings of :data:`RESAMPLING`
    (windowed-sinc, Hann window, 6 zero crossings, roll-off 0.99: torchaudio's
    defaults, written out); a clip already at 22,050 Hz is not touched.  Resampling
    ``n`` samples at ``r`` Hz gives ``ceil(n * 22050 / r)`` samples.  Then, when
    ``duration_s`` is given, the audio is cut to its first
    ``round(duration_s * 22050)`` samples or zero-padded at the end to that length
    (needed to batch clips of different lengths).  Last, ``normalize``:

    * ``'peak'`` (default): divided by its maximum ``|x|`` (after cropping), so it
      lies in [-1, 1] with a peak of exactly 1 -- what SoundNet-8 expects (it scales
      by 256 itself).  Silence stays all zeros.
    * ``'none'``: physical units kept (sound pressure in Pa for synthetic clips,
      :mod:`synth.dataset.clip`; file units for real ones), for studies of loudness.

    Before all of this, a synthetic source given ``chain`` passes the clip through the recording
    chain (:func:`synth.sound.chain.apply_chain`, at the clip's own rate, seeded by its scene seed);
    without ``duration_s`` the chained clip is zero-padded or cut back to the dry clip's length, so
    that clips batch as the dry ones do.
``image`` : float32 tensor in [0, 1], only for ``modality`` ``'visual'`` or ``'av'``
    The video frames are ``(n_frames, H, W, 3)`` uint8 RGB; a frame becomes
    ``(3, H, W)`` divided by 255, at the video's own resolution (no resizing or
    mean/std normalization: the visual stream is trained from scratch).  With
    ``frames_per_clip=None`` (default) it is the middle frame ``n_frames // 2``,
    shape ``(3, H, W)``; with ``frames_per_clip=K`` it is ``(K, 3, H, W)``, the frames
    ``floor((2k + 1) * n_frames / (2K))`` for ``k = 0 .. K-1`` -- the middle frames of
    K equal segments of the clip (K=1 gives the middle frame).
``material`` : int64 tensor of shape (n_slots,)
    Index of each object's material in ``materials``, objects in slot order
    (``slot_order``): ``'first_impact'`` (default) puts them in the order of their first
    impacts (the clip's ``object_order``, :func:`synth.physics.events.impact_order`), which
    the audio can tell apart; ``'sampling'`` keeps the order the scene drew them in (the
    order of ``labels.json``'s ``objects``; the only order before ``object_order`` existed).
    Empty slots hold :data:`IGNORE_INDEX` (-100, ``cross_entropy``'s default ``ignore_index``).
``attributes`` : float32 tensor of shape (n_slots, 9)
    The nine shape attributes as 0/1 in :data:`synth.dataset.clip.ATTRIBUTE_NAMES` order;
    empty slots hold 0.
``slot_mask`` : bool tensor of shape (n_slots,)
    True for the slots holding an object (the first ``n_objects``).
``index`` : int and ``clip_id`` : str
    The clip index in its data set and its name (``clip_000007``).

A clip with more objects than ``n_slots`` raises :class:`DataError` by default
(``overflow='error'``); ``overflow='truncate'`` keeps its first ``n_slots``
objects in slot order.  The audio is always in a sample, whatever the modality (the
networks ignore inputs their modality does not use).

Real clips (:class:`RealClipDataset`) give ``audio`` as above, ``label`` (int64
scalar, index into the label list), ``group`` (str, ``''`` when the manifest has
none), ``index`` (row order in the manifest) and ``clip_id``.

Train/test split
----------------
The paper uses 95 % of the videos for training and 5 % for testing (Sec. 6.3).
:func:`scene_split` assigns a *scene seed* (the ``seed`` of a manifest record, the
seed the scene was simulated with) to the test split when
``int(sha256(str(seed)).hexdigest()[:16], 16) / 16**16 < test_fraction``; so all clips
of one scene fall on one side, the split does not depend on the folder's size,
order or Python's hash seed, and about ``test_fraction`` of the scenes are tested.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence, TypedDict

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from synth.dataset.clip import ATTRIBUTE_NAMES, labels_object_order
from synth.errors import ConfigError
from synth.materials import SOUND20K_MATERIALS

from .soundnet import SAMPLE_RATE_HZ
from .two_stream import MODALITIES

__all__ = [
    "SAMPLE_RATE_HZ",
    "MODALITIES",
    "NORMALIZATIONS",
    "OVERFLOWS",
    "SLOT_ORDERS",
    "SYNTHESIS_PLACES",
    "CHAIN_DRAWS",
    "DRY_FIELDS",
    "chain_draw_seed",
    "PlannedClip",
    "SPLITS",
    "IGNORE_INDEX",
    "RESAMPLING",
    "DEFAULT_TEST_FRACTION",
    "DataError",
    "TrainingError",
    "FeatureError",
    "ClipSet",
    "open_clips",
    "ClipSample",
    "RealClipSample",
    "prepare_audio",
    "frame_indices",
    "prepare_image",
    "slot_targets",
    "scene_split",
    "OnTheFlyClips",
    "ClipFolder",
    "ShardClips",
    "RealClipDataset",
    "ManifestClips",
    "group_split",
]

NORMALIZATIONS = ("peak", "none")
OVERFLOWS = ("error", "truncate")
#: How a clip's objects fill the slots (see the module docstring).
SLOT_ORDERS = ("first_impact", "sampling")
SPLITS = ("train", "test", None)
#: Where an on-the-fly clip is synthesized: in the process that simulates it, or batched on the training device.
SYNTHESIS_PLACES = ("workers", "device")
#: How often a clip's recording chain is drawn: once (seeded by the clip's scene seed), or again every epoch.
CHAIN_DRAWS = ("per_clip", "per_epoch")
#: The fields of a dry sample (``chain_draws='per_epoch'``) that :meth:`OnTheFlyClips.wet` turns into ``audio``.
DRY_FIELDS = ("dry_audio", "sample_rate_hz", "chain_seed")

#: Material target of an empty slot (``torch.nn.functional.cross_entropy``'s default ``ignore_index``).
IGNORE_INDEX = -100

#: Settings of ``torchaudio.functional.resample`` (torchaudio's defaults, fixed here so that
#: a torchaudio upgrade cannot change the samples silently).
RESAMPLING: Mapping[str, Any] = {"lowpass_filter_width": 6, "rolloff": 0.99, "resampling_method": "sinc_interp_hann"}
#: Largest reduced factor of a resampling ratio used as is.  torchaudio's polyphase kernel has
#: (new / gcd) x (orig / gcd) taps, so a rate such as 44,153 Hz (a GUS patch tuned by its rate; gcd 1 with
#: 22,050) would build a 4 GB kernel: such ratios are approximated by the nearest fraction with terms up
#: to this (relative error below 1e-6, a pitch change under 0.002 cents).
MAX_RESAMPLING_FACTOR = 2000

#: Zhang et al. 2017, Sec. 6.3: "we used 95% of the videos for training, and 5% for testing".
DEFAULT_TEST_FRACTION = 0.05

_VISUAL_MODALITIES = ("visual", "av")

#: Processes that rendered frames for OnTheFlyClips themselves (a forked child inherits the set, not the GL state).
_RENDERING_PIDS: set[int] = set()


class DataError(ConfigError):
    """A clip source cannot be turned into samples; the message names the clip or file."""


class TrainingError(ConfigError):
    """A training run cannot start or continue (bad config, device, resume mismatch)."""


class FeatureError(ConfigError):
    """A feature-extraction or transfer input is unusable; the message names the argument."""


class ClipSample(TypedDict, total=False):
    """One synthetic sample (see the module docstring for the conventions)."""

    audio: torch.Tensor  # (n_samples,) float32, 22,050 Hz
    image: torch.Tensor  # (3, H, W) or (K, 3, H, W) float32 in [0, 1]; visual modalities only
    material: torch.Tensor  # (n_slots,) int64, IGNORE_INDEX in empty slots
    attributes: torch.Tensor  # (n_slots, 9) float32, 0 in empty slots
    slot_mask: torch.Tensor  # (n_slots,) bool
    index: int
    clip_id: str


class RealClipSample(TypedDict):
    """One real-recording sample."""

    audio: torch.Tensor  # (n_samples,) float32, 22,050 Hz
    label: torch.Tensor  # () int64
    group: str
    index: int
    clip_id: str


# --- argument checks ----------------------------------------------------------------------


def _check_choice(owner: str, name: str, value: Any, options: Sequence[Any]) -> Any:
    if value not in options:
        raise ValueError(f"The '{name}' parameter of {owner} must be one of {tuple(options)}; got {value!r} instead.")
    return value


def _check_positive_int(owner: str, name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"The '{name}' parameter of {owner} must be an integer >= 1; got {value!r} instead.")
    return int(value)


def _check_duration(owner: str, duration_s: Any) -> float | None:
    if duration_s is None:
        return None
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)) or not (
        math.isfinite(duration_s) and duration_s > 0 and round(duration_s * SAMPLE_RATE_HZ) >= 1
    ):
        raise ValueError(
            f"The 'duration_s' parameter of {owner} must be None or a number of seconds > 0 "
            f"(at least one sample at {SAMPLE_RATE_HZ} Hz); got {duration_s!r} instead."
        )
    return float(duration_s)


def _check_test_fraction(owner: str, test_fraction: Any) -> float:
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"The 'test_fraction' parameter of {owner} must be in [0, 1]; got {test_fraction!r} instead.")
    return float(test_fraction)


def _check_names(owner: str, name: str, values: Any) -> tuple[str, ...]:
    if isinstance(values, str) or not isinstance(values, Sequence) or not values:
        raise ValueError(f"The '{name}' parameter of {owner} must be a non-empty list of names; got {values!r} instead.")
    names = tuple(values)
    bad = [v for v in names if not isinstance(v, str) or not v]
    if bad:
        raise ValueError(f"The '{name}' parameter of {owner} must hold non-empty strings; got {bad!r}.")
    repeated = sorted({v for v in names if names.count(v) > 1})
    if repeated:
        raise ValueError(f"The '{name}' parameter of {owner} names {repeated!r} more than once.")
    return names


# --- the shared conversions ---------------------------------------------------------------


def prepare_audio(
    samples: np.ndarray | torch.Tensor,
    *,
    sample_rate_hz: int,
    normalize: str = "peak",
    duration_s: float | None = None,
) -> torch.Tensor:
    """Mono audio at any rate to the model's input: resample, crop/pad, normalize.

    Parameters
    ----------
    samples : array of shape (n,) or (n, n_channels)
        Audio samples; channels are averaged.
    sample_rate_hz : int > 0
        Rate of ``samples``.
    normalize : {'peak', 'none'}, default='peak'
        See the module docstring.
    duration_s : float > 0, optional
        Crop to / zero-pad at the end to ``round(duration_s * 22050)`` samples.

    Returns
    -------
    Tensor of float32, shape (n_out,), 22,050 Hz
        ``n_out = ceil(n * 22050 / sample_rate_hz)``, or the ``duration_s`` length.

    Raises
    ------
    DataError
        For empty audio, a wrong shape, or NaN / Inf samples.
    ValueError
        For a bad ``sample_rate_hz``, ``normalize`` or ``duration_s``.
    """
    import torchaudio.functional as AF

    owner = "prepare_audio"
    if isinstance(sample_rate_hz, bool) or int(sample_rate_hz) != sample_rate_hz or sample_rate_hz <= 0:
        raise ValueError(f"'sample_rate_hz' must be a positive integer number of Hz; got {sample_rate_hz!r}")
    _check_choice(owner, "normalize", normalize, NORMALIZATIONS)
    duration_s = _check_duration(owner, duration_s)
    x = torch.as_tensor(np.asarray(samples) if not isinstance(samples, torch.Tensor) else samples)
    if x.ndim == 2:
        x = x[:, 0] if x.shape[1] == 1 else x.to(torch.float32).mean(dim=1)
    if x.ndim != 1 or x.shape[0] == 0:
        raise DataError(f"audio must be mono samples of shape (n,) or (n, n_channels) with n >= 1; got {tuple(x.shape)}")
    x = x.to(torch.float32)
    if not bool(torch.isfinite(x).all()):
        raise DataError("audio contains NaN or Inf samples")
    rate = int(sample_rate_hz)
    if rate != SAMPLE_RATE_HZ:
        ratio = Fraction(SAMPLE_RATE_HZ, rate)
        if max(ratio.numerator, ratio.denominator) > MAX_RESAMPLING_FACTOR:
            ratio = ratio.limit_denominator(MAX_RESAMPLING_FACTOR)
        x = AF.resample(x, ratio.denominator, ratio.numerator, **RESAMPLING)
    if duration_s is not None:
        n = int(round(duration_s * SAMPLE_RATE_HZ))
        x = x[:n] if x.shape[0] >= n else torch.cat([x, x.new_zeros(n - x.shape[0])])
    if normalize == "peak":
        peak = x.abs().max()
        if peak > 0:
            x = x / peak
    return x.contiguous()


def frame_indices(n_frames: int, frames_per_clip: int | None = None) -> list[int]:
    """The frames a sample uses: ``[n_frames // 2]``, or ``floor((2k + 1) n / (2K))`` for k < K."""
    n = _check_positive_int("frame_indices", "n_frames", n_frames)
    k = 1 if frames_per_clip is None else _check_positive_int("frame_indices", "frames_per_clip", frames_per_clip)
    return [((2 * i + 1) * n) // (2 * k) for i in range(k)]


def prepare_image(frames: np.ndarray, *, frames_per_clip: int | None = None, preselected: bool = False,
                  channels: int = 3) -> torch.Tensor:
    """Video frames ``(n_frames, H, W, 3)`` uint8 to ``(C, H, W)`` (or ``(K, C, H, W)``) float32 in [0, 1].

    With ``preselected`` the frames are already the :func:`frame_indices` ones (K of them).  ``channels``: 3
    (RGB) or 1 (the first channel: silhouettes, whose three channels are equal).

    Raises
    ------
    DataError
        If ``frames`` is not uint8 of shape (n_frames >= 1, H, W, 3).
    """
    array = np.asarray(frames)
    if array.dtype != np.uint8 or array.ndim != 4 or array.shape[-1] != 3 or array.shape[0] < 1:
        raise DataError(f"video frames must be uint8 of shape (n_frames, H, W, 3); got {array.dtype} {array.shape}")
    if preselected:
        expected = 1 if frames_per_clip is None else frames_per_clip
        if array.shape[0] != expected:
            raise DataError(f"expected {expected} preselected frame(s); got {array.shape[0]}")
        chosen = array
    else:
        chosen = array[frame_indices(array.shape[0], frames_per_clip)]
    if channels not in (1, 3):
        raise DataError(f"image channels must be 1 or 3; got {channels!r}")
    image = torch.from_numpy(np.ascontiguousarray(chosen[..., :channels])).permute(0, 3, 1, 2).to(torch.float32) / 255.0
    image = image.contiguous()
    return image[0] if frames_per_clip is None else image


def slot_targets(
    objects: Sequence[Mapping[str, Any]],
    *,
    materials: Sequence[str],
    n_slots: int,
    overflow: str = "error",
    where: str = "clip",
    order: Sequence[int] | None = None,
) -> dict[str, torch.Tensor]:
    """Per-slot targets of a clip's objects (``labels.json`` ``objects`` entries).

    ``order``: indices into ``objects`` that fill slots 0, 1, ... (a permutation, such as the clip's
    ``object_order``); None keeps the given order.

    Returns ``{'material': (n_slots,) int64, 'attributes': (n_slots, 9) float32,
    'slot_mask': (n_slots,) bool}``; empty slots hold :data:`IGNORE_INDEX` and 0.

    Raises
    ------
    DataError
        For more objects than ``n_slots`` with ``overflow='error'``, a material not in
        ``materials``, or missing attributes; the message starts with ``where``.
    """
    n_slots = _check_positive_int("slot_targets", "n_slots", n_slots)
    _check_choice("slot_targets", "overflow", overflow, OVERFLOWS)
    objects = list(objects)
    if order is not None:
        order = [int(i) for i in order]
        if sorted(order) != list(range(len(objects))):
            raise DataError(f"{where}: object order {order} is not a permutation of its {len(objects)} objects")
        objects = [objects[i] for i in order]
    if len(objects) > n_slots:
        if overflow == "error":
            raise DataError(
                f"{where}: {len(objects)} objects but n_slots={n_slots}; raise n_slots or pass overflow='truncate'"
            )
        objects = objects[:n_slots]
    material = torch.full((n_slots,), IGNORE_INDEX, dtype=torch.int64)
    attributes = torch.zeros((n_slots, len(ATTRIBUTE_NAMES)), dtype=torch.float32)
    slot_mask = torch.zeros((n_slots,), dtype=torch.bool)
    lookup = {name: i for i, name in enumerate(materials)}
    for slot, obj in enumerate(objects):
        name = obj.get("material")
        if name not in lookup:
            raise DataError(f"{where}: object {slot} has material {name!r}, which is not in materials {tuple(materials)}")
        values = obj.get("attributes") or {}
        missing = [a for a in ATTRIBUTE_NAMES if a not in values]
        if missing:
            raise DataError(f"{where}: object {slot} lacks the shape attribute(s) {missing}")
        material[slot] = lookup[name]
        attributes[slot] = torch.tensor([float(bool(values[a])) for a in ATTRIBUTE_NAMES])
        slot_mask[slot] = True
    return {"material": material, "attributes": attributes, "slot_mask": slot_mask}


def scene_split(seed: int, *, test_fraction: float = DEFAULT_TEST_FRACTION) -> str:
    """``'test'`` or ``'train'`` for a scene seed, by hashing it (see the module docstring)."""
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"'test_fraction' must be in [0, 1]; got {test_fraction!r}")
    if isinstance(seed, bool) or int(seed) != seed:
        raise ValueError(f"a scene seed must be an integer; got {seed!r}")
    return _hashed_split(str(int(seed)), test_fraction)


def _hashed_split(key: str, test_fraction: float) -> str:
    """``'test'`` when the first 64 bits of sha256(key), as a fraction of 2^64, fall below ``test_fraction``."""
    u = int(hashlib.sha256(key.encode()).hexdigest()[:16], 16) / 16**16
    return "test" if u < test_fraction else "train"


def group_split(group: str, *, test_fraction: float = DEFAULT_TEST_FRACTION) -> str:
    """``'test'`` or ``'train'`` for a real clip's split group (a video, an object), hashed as :func:`scene_split`
    hashes a scene seed: every clip of a group falls on one side."""
    if not 0.0 <= test_fraction <= 1.0:
        raise ValueError(f"'test_fraction' must be in [0, 1]; got {test_fraction!r}")
    return _hashed_split(f"group:{group}", test_fraction)


class _SampleBuilder:
    """The checked options shared by the synthetic sources, and the sample they make."""

    def __init__(self, owner: str, *, modality, materials, n_slots, normalize, duration_s, frames_per_clip, overflow,
                 chain=None, slot_order="first_impact", image_channels=3, chain_draws="per_clip"):
        from synth.sound.chain import load_chain_config

        self.modality = _check_choice(owner, "modality", modality, MODALITIES)
        self.materials = _check_names(owner, "materials", materials)
        self.n_slots = _check_positive_int(owner, "n_slots", n_slots)
        self.normalize = _check_choice(owner, "normalize", normalize, NORMALIZATIONS)
        self.duration_s = _check_duration(owner, duration_s)
        self.frames_per_clip = (
            None if frames_per_clip is None else _check_positive_int(owner, "frames_per_clip", frames_per_clip)
        )
        self.overflow = _check_choice(owner, "overflow", overflow, OVERFLOWS)
        self.slot_order = _check_choice(owner, "slot_order", slot_order, SLOT_ORDERS)
        self.chain = load_chain_config(chain)
        self.image_channels = _check_choice(owner, "image_channels", image_channels, (1, 3))
        self.chain_draws = _check_choice(owner, "chain_draws", chain_draws, CHAIN_DRAWS)
        if self.chain_draws == "per_epoch" and self.chain.is_off:
            raise DataError(f"{owner}: chain_draws='per_epoch' draws a recording chain every epoch; it needs a "
                            f"chain (got {self.chain.name!r})")

    @property
    def needs_video(self) -> bool:
        return self.modality in _VISUAL_MODALITIES

    def build(self, *, audio, sample_rate_hz, objects, frames, index: int, clip_id: str, where: str,
              frames_preselected: bool = False, chain_seed: int | None = None,
              object_order: Sequence[int] | None = None) -> ClipSample:
        try:
            if self.chain_draws == "per_epoch":
                if chain_seed is None:
                    raise DataError("a recording chain needs the clip's seed")
                sample: ClipSample = {"dry_audio": torch.from_numpy(np.ascontiguousarray(_mono(audio))),
                                      "sample_rate_hz": int(sample_rate_hz), "chain_seed": int(chain_seed)}
            else:
                sample = {"audio": self.audio_tensor(audio, sample_rate_hz=sample_rate_hz, chain_seed=chain_seed)}
            if self.needs_video:
                if frames is None:
                    raise DataError(f"modality={self.modality!r} needs video frames, and the clip has none")
                sample["image"] = prepare_image(frames, frames_per_clip=self.frames_per_clip,
                                                preselected=frames_preselected, channels=self.image_channels)
        except DataError as exc:
            raise DataError(f"{where}: {exc}") from None
        sample.update(slot_targets(objects, materials=self.materials, n_slots=self.n_slots, overflow=self.overflow,
                                   where=where, order=object_order if self.slot_order == "first_impact" else None))
        sample["index"] = int(index)
        sample["clip_id"] = clip_id
        return sample

    def audio_tensor(self, audio, *, sample_rate_hz: int, chain_seed: int | None) -> torch.Tensor:
        """A clip's audio through the chain (when there is one, seeded by ``chain_seed``) as the network's input."""
        if not self.chain.is_off:
            audio = _apply_chain(audio, sample_rate_hz=sample_rate_hz, chain=self.chain, seed=chain_seed,
                                 keep_length=self.duration_s is None)
        return prepare_audio(audio, sample_rate_hz=sample_rate_hz, normalize=self.normalize,
                             duration_s=self.duration_s)


def chain_draw_seed(chain_seed: int, epoch: int, view: int = 0) -> int:
    """The seed of a clip's recording chain in ``epoch`` when it is drawn every epoch: the clip's own seed in
    epoch 0 (the draw of ``chain_draws='per_clip'``), then one derived from (seed, epoch) by NumPy's
    ``SeedSequence``.  ``view`` > 0 (the second view of a consistency loss, ``TrainConfig.consistency``) is
    another draw of the same epoch, derived from (seed, epoch, view)."""
    if view:
        return int(np.random.SeedSequence([int(chain_seed), int(epoch), int(view)]).generate_state(1, dtype=np.uint32)[0])
    if epoch == 0:
        return int(chain_seed)
    return int(np.random.SeedSequence([int(chain_seed), int(epoch)]).generate_state(1, dtype=np.uint32)[0])


def _mono(audio) -> np.ndarray:
    """What the chain hears of a clip: its one channel, or the mean of its channels (summed in float64)."""
    samples = np.asarray(audio)
    if samples.ndim == 2:
        samples = samples[:, 0] if samples.shape[1] == 1 else samples.mean(axis=1, dtype=np.float64).astype(np.float32)
    return samples


def _apply_chain(audio, *, sample_rate_hz: int, chain, seed: int | None, keep_length: bool) -> np.ndarray:
    """The recording chain on a clip's audio (channels averaged first), seeded by its scene seed.

    With ``keep_length`` (no ``duration_s``) the result is zero-padded or cut back to the dry clip's length, so
    that chained clips batch as the dry ones do (the chain's ``timing`` lever changes lengths)."""
    from synth.errors import AudioError
    from synth.sound.chain import apply_chain

    samples = _mono(audio)
    if seed is None:
        raise DataError("a recording chain needs the clip's seed")
    try:
        wet = apply_chain(samples, sample_rate_hz=int(sample_rate_hz), config=chain, seed=int(seed))[0]
    except AudioError as exc:
        raise DataError(f"recording chain '{chain.name}': {exc}") from None
    if keep_length and len(wet) != len(samples):
        wet = wet[: len(samples)] if len(wet) > len(samples) else np.concatenate(
            [wet, np.zeros(len(samples) - len(wet), dtype=wet.dtype)])
    return wet


class _SampleOptions:
    """Read-only views of the checked sample options (``self._builder``)."""

    _builder: _SampleBuilder

    @property
    def modality(self) -> str:
        return self._builder.modality

    @property
    def materials(self) -> tuple[str, ...]:
        return self._builder.materials

    @property
    def n_slots(self) -> int:
        return self._builder.n_slots

    @property
    def image_channels(self) -> int:
        """The visual stream's input channels: 1 for silhouettes, else 3."""
        return self._builder.image_channels

    @property
    def slot_order(self) -> str:
        return self._builder.slot_order


# --- on-the-fly synthesis -----------------------------------------------------------------


class OnTheFlyClips(_SampleOptions, IterableDataset):
    """Clips synthesized inside the DataLoader workers (paper Sec. 5, generated on demand).

    Clip ``i`` is :func:`synth.dataset.generate.generate_clip` ``(config, seed, i)`` -- a pure
    function of ``(config, seed, i)`` (its scenario and scene seed come from
    ``SeedSequence([seed, i])``), so clips are distinct, and reproducible whatever
    the worker count.  Worker ``w`` of ``W`` takes every ``W``-th entry, starting at
    ``w``, of the order: ``0 .. n_clips-1`` (so the indices ``i ≡ w (mod W)``), or
    with ``shuffle`` a permutation drawn from ``SeedSequence([seed, epoch])``.
    Together the workers yield each clip ``0 .. n_clips-1`` exactly once per pass.
    Modal models (tet meshes, eigensolves) are shared between workers and runs
    through the on-disk cache (:mod:`synth.cache`, ``$AUDIBLE_SHAPES_CACHE``).

    Parameters
    ----------
    config : synth.dataset.generate.DatasetConfig
    seed : int
        Dataset seed (as :func:`synth.dataset.generate.generate_dataset`).
    n_clips : int >= 1
    modality : {'audio', 'visual', 'av'}, default='audio'
        'visual' and 'av' render video frames (``config``'s fps, resolution, appearance).
    materials : sequence of str, default=SOUND20K_MATERIALS
        Material classes; a sample's ``material`` indexes this list.  Every material
        of ``config`` must be in it.
    n_slots : int >= 1, default=1
    normalize : {'peak', 'none'}, default='peak'
    duration_s : float > 0, optional
        Crop / pad the audio; default: the config's clip length.
    frames_per_clip : int >= 1, optional
        Frames per image (``(K, 3, H, W)``); default: the middle frame, ``(3, H, W)``.
    overflow : {'error', 'truncate'}, default='error'
        For clips with more objects than ``n_slots``.
    slot_order : {'first_impact', 'sampling'}, default='first_impact'
        Which object fills which slot (see the module docstring).
    shuffle : bool, default=False
    epoch : int >= 0, default=0
        Seeds the permutation with ``shuffle``; see :meth:`set_epoch`.
    split : {'train', 'test', None}, default=None
        None: clips ``0 .. n_clips-1``; else those of them whose scene seed
        :func:`scene_split` puts there (as :class:`ClipFolder` splits the same clips).
    test_fraction : float in [0, 1], default=0.05
    chain : str, path or synth.sound.chain.ChainConfig, optional
        A recording chain (``configs/chains/``) applied to each clip's audio before it becomes a tensor,
        at the clip's own rate, seeded by the clip's scene seed: the same chain for a clip whatever the
        epoch or worker, and the same as :class:`ClipFolder` applies to that clip.  Default: none (dry).
    synthesis : {'workers', 'device'}, default='workers'
        Where the modal sound is synthesized.  ``'device'`` (audio only): a DataLoader worker only simulates
        and plans its clips (:meth:`plan`: physics, modal models, the objects'
        :class:`synth.sound.audio.ModalTerms`) and yields a :class:`PlannedClip`; the consumer synthesizes
        ``synthesis_batch`` of them at once in torch on ``synthesis_device``
        (:func:`av_models.batched_synthesis.synthesize_plans_batch`) with :meth:`finish_stream`.  The samples
        equal the ``'workers'`` path's to float rounding (float64).  Iterated in the main process (no
        workers), the stream does both itself.
    synthesis_device : str or torch.device, default='cpu'
    synthesis_batch : int >= 1, default=32
        Clips synthesized per torch call.
    chain_draws : {'per_clip', 'per_epoch'}, default='per_clip'
        ``'per_epoch'`` (with a ``chain``): the samples are *dry*: they hold the clip's audio before the chain
        (``dry_audio``, ``sample_rate_hz``, ``chain_seed``) instead of ``audio``, and :meth:`wet` makes the
        sample of an epoch, through a chain drawn again for it (:func:`chain_draw_seed`; epoch 0 is the
        ``'per_clip'`` draw).  For clips synthesized once and kept in memory, so that every epoch hears
        each clip in another room, microphone and noise.

    Notes
    -----
    Rendering (``'visual'``, ``'av'``) in workers forked from a process that has already
    rendered hangs: the EGL / OSMesa (llvmpipe) state does not survive ``fork()``.  A worker
    that finds OpenGL loaded before it rendered anything raises :class:`DataError` instead;
    use ``DataLoader(..., multiprocessing_context='spawn')`` (or ``'forkserver'``) then.
    Audio-only workers fork safely.

    Examples
    --------
    >>> ds = OnTheFlyClips(load_dataset_config('tiny'), seed=0, n_clips=8, n_slots=3)  # doctest: +SKIP
    >>> batch = next(iter(DataLoader(ds, batch_size=4, num_workers=2)))  # doctest: +SKIP

    Workers that only simulate, the sound synthesized in batches on a GPU:

    >>> ds = OnTheFlyClips(load_dataset_config('tiny'), seed=0, n_clips=64, synthesis='device',
    ...                    synthesis_device='cuda')  # doctest: +SKIP
    >>> samples = ds.finish_stream(DataLoader(ds, batch_size=None, num_workers=8))  # doctest: +SKIP
    """

    def __init__(
        self,
        config,
        *,
        seed: int,
        n_clips: int,
        modality: str = "audio",
        materials: Sequence[str] = SOUND20K_MATERIALS,
        n_slots: int = 1,
        normalize: str = "peak",
        duration_s: float | None = None,
        frames_per_clip: int | None = None,
        overflow: str = "error",
        shuffle: bool = False,
        epoch: int = 0,
        split: str | None = None,
        test_fraction: float = DEFAULT_TEST_FRACTION,
        chain=None,
        slot_order: str = "first_impact",
        synthesis: str = "workers",
        synthesis_device="cpu",
        synthesis_batch: int = 32,
        chain_draws: str = "per_clip",
    ) -> None:
        from synth.dataset.generate import DatasetConfig

        owner = "OnTheFlyClips"
        self.synthesis = _check_choice(owner, "synthesis", synthesis, SYNTHESIS_PLACES)
        self.synthesis_device = synthesis_device
        self.synthesis_batch = _check_positive_int(owner, "synthesis_batch", synthesis_batch)
        self.split = _check_choice(owner, "split", split, SPLITS)
        self.test_fraction = _check_test_fraction(owner, test_fraction)
        self._indices: list[int] | None = None
        if not isinstance(config, DatasetConfig):
            raise TypeError(f"The 'config' parameter of {owner} must be a synth.dataset.generate.DatasetConfig; "
                            f"got {type(config).__name__} instead.")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"The 'seed' parameter of {owner} must be an integer >= 0; got {seed!r} instead.")
        self.config = config
        self.seed = int(seed)
        self.n_clips = _check_positive_int(owner, "n_clips", n_clips)
        self._builder = _SampleBuilder(owner, modality=modality, materials=materials, n_slots=n_slots,
                                       normalize=normalize, duration_s=duration_s, frames_per_clip=frames_per_clip,
                                       overflow=overflow, chain=chain, slot_order=slot_order,
                                       image_channels=1 if config.appearance == "silhouette" else 3,
                                       chain_draws=chain_draws)
        if getattr(config, "chain", None) is not None and not self._builder.chain.is_off:
            raise DataError(f"{owner}: dataset config '{config.name}' already applies the recording chain "
                            f"{config.chain!r}; pass chain=None or drop 'chain' from the dataset config")
        unknown = [m for m in config.materials if m not in self._builder.materials]
        if unknown:
            raise DataError(f"{owner}: dataset config '{config.name}' samples material(s) {unknown}, which are not "
                            f"in materials {self._builder.materials}")
        if self.synthesis == "device" and self._builder.needs_video:
            raise DataError(f"{owner}: synthesis='device' is for audio-only streams (the frames are rendered from "
                            f"the finished clip); got modality={modality!r}")
        self.shuffle = bool(shuffle)
        self.epoch = 0
        self.set_epoch(epoch)

    def set_epoch(self, epoch: int) -> None:
        """Choose the permutation of the next pass (with ``shuffle``); call before iterating.

        Workers copy the dataset when an iterator starts, so with ``persistent_workers=True``
        a later ``set_epoch`` does not reach them.
        """
        if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
            raise ValueError(f"'epoch' must be an integer >= 0; got {epoch!r}")
        self.epoch = int(epoch)

    def indices(self) -> list[int]:
        """The clip indices of the split, ascending."""
        if self._indices is None:
            if self.split is None:
                self._indices = list(range(self.n_clips))
            else:
                from synth.dataset.generate import clip_spec

                self._indices = [i for i in range(self.n_clips)
                                 if scene_split(clip_spec(self.config, self.seed, i)[1],
                                                test_fraction=self.test_fraction) == self.split]
        return self._indices

    def order(self) -> list[int]:
        """The clip indices of one pass in order (before they are dealt to the workers)."""
        indices = self.indices()
        if not self.shuffle:
            return list(indices)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch]))
        return [indices[int(i)] for i in rng.permutation(len(indices))]

    def __len__(self) -> int:
        return len(self.indices())

    def _check_index(self, index) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < self.n_clips:
            raise IndexError(f"clip index must be in [0, {self.n_clips}); got {index!r}")
        return int(index)

    def sample(self, index: int) -> ClipSample:
        """Synthesize clip ``index`` and convert it (what the iterator yields for it)."""
        from synth.dataset.generate import generate_clip

        index = self._check_index(index)
        if self.synthesis == "device":
            return self.finish([self.plan(index)])[0]
        clip = generate_clip(self.config, self.seed, index, video=False)
        chosen = None
        if self._builder.needs_video:
            # render only the frames the sample uses (the same images as in the clip's full video)
            n_frames = int(math.floor(clip.duration_s * self.config.video_fps + 0.5))
            chosen = frame_indices(n_frames, self._builder.frames_per_clip)
            _RENDERING_PIDS.add(os.getpid())
            clip = clip.with_frames(fps=self.config.video_fps, resolution=self.config.video_resolution,
                                    appearance=self.config.appearance, frame_indices=chosen)
        return self._sample_of(clip, index, frames_preselected=chosen is not None)

    def _sample_of(self, clip, index: int, *, frames_preselected: bool = False) -> ClipSample:
        from synth.dataset.generate import clip_id

        objects = [{"material": o.material, "attributes": o.attributes} for o in clip.objects]
        return self._builder.build(audio=clip.audio, sample_rate_hz=clip.sample_rate_hz, objects=objects,
                                   frames=clip.frames, index=index, clip_id=clip_id(index),
                                   where=f"clip {index} of '{self.config.name}' (seed {self.seed})",
                                   frames_preselected=frames_preselected, chain_seed=clip.seed,
                                   object_order=clip.object_order)

    @property
    def chain_draws(self) -> str:
        return self._builder.chain_draws

    def wet(self, sample: ClipSample, epoch: int, view: int = 0) -> ClipSample:
        """The training sample of a dry sample (``chain_draws='per_epoch'``) in ``epoch``: its audio through the
        chain drawn for that epoch, as :meth:`sample` would give it with that draw.  ``view`` > 0: another draw
        of the same epoch (:func:`chain_draw_seed`), the second view of a consistency loss."""
        missing = [field for field in DRY_FIELDS if field not in sample]
        if missing:
            raise DataError(f"{type(self).__name__}.wet: the sample has no {missing} (it is not a dry sample of "
                            f"chain_draws='per_epoch')")
        if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
            raise ValueError(f"The 'epoch' parameter of {type(self).__name__}.wet must be an integer >= 0; "
                             f"got {epoch!r} instead.")
        if isinstance(view, bool) or not isinstance(view, (int, np.integer)) or view < 0:
            raise ValueError(f"The 'view' parameter of {type(self).__name__}.wet must be an integer >= 0; "
                             f"got {view!r} instead.")
        wet = {k: v for k, v in sample.items() if k not in DRY_FIELDS}
        seed = chain_draw_seed(int(sample["chain_seed"]), int(epoch), int(view))
        try:
            wet["audio"] = self._builder.audio_tensor(sample["dry_audio"].numpy(),
                                                      sample_rate_hz=int(sample["sample_rate_hz"]), chain_seed=seed)
        except DataError as exc:
            raise DataError(f"clip {sample.get('index')} of '{self.config.name}' (seed {self.seed}): {exc}") from None
        return wet

    def plan(self, index: int) -> "PlannedClip":
        """Clip ``index`` simulated and planned, not yet synthesized (what a worker yields with
        ``synthesis='device'``); :meth:`finish` makes samples of such plans."""
        from synth.dataset.generate import plan_generated_clip

        index = self._check_index(index)
        return PlannedClip(index=index, plan=plan_generated_clip(self.config, self.seed, index))

    def finish(self, planned: Sequence["PlannedClip"]) -> list[ClipSample]:
        """The samples of ``planned`` (:meth:`plan`), their sound synthesized in one batched torch call
        on ``synthesis_device`` (in buckets of ``synthesis_batch`` objects), in the same order."""
        from synth.dataset.generate import finish_generated_clip

        from .batched_synthesis import synthesize_plans_batch

        planned = list(planned)
        per_plan = synthesize_plans_batch([p.plan for p in planned], device=self.synthesis_device,
                                          bucket_size=self.synthesis_batch)
        return [self._sample_of(finish_generated_clip(self.config, p.plan, sounds), p.index)
                for p, sounds in zip(planned, per_plan)]

    def finish_stream(self, items: Iterable) -> Iterator[ClipSample]:
        """Samples of a stream of :class:`PlannedClip` (e.g. a ``DataLoader(self, batch_size=None, num_workers=W)``
        with ``synthesis='device'``), ``synthesis_batch`` plans synthesized at a time, in the stream's order;
        items that are already samples pass through."""
        buffer: list[PlannedClip] = []
        for item in items:
            if not isinstance(item, PlannedClip):
                yield item
                continue
            buffer.append(item)
            if len(buffer) >= self.synthesis_batch:
                yield from self.finish(buffer)
                buffer = []
        if buffer:
            yield from self.finish(buffer)

    def _check_fork_safe_rendering(self) -> None:
        """Fail fast instead of hanging when a forked worker would render with inherited OpenGL state."""
        if not self._builder.needs_video or "OpenGL" not in sys.modules or os.getpid() in _RENDERING_PIDS:
            return
        raise DataError(
            f"OnTheFlyClips(modality={self.modality!r}): this DataLoader worker was forked from a process that had "
            f"already loaded OpenGL (it rendered video, or imported pyrender); OpenGL contexts (EGL / OSMesa "
            f"llvmpipe threads) do not survive fork(), so rendering here would hang. Create the DataLoader with "
            f"multiprocessing_context='spawn' (or 'forkserver'), or keep the main process from rendering."
        )

    def __iter__(self) -> Iterator[ClipSample]:
        info = get_worker_info()
        worker, n_workers = (0, 1) if info is None else (info.id, info.num_workers)
        if info is not None:
            self._check_fork_safe_rendering()
        indices = self.order()[worker::n_workers]
        if self.synthesis == "workers":
            for index in indices:
                yield self.sample(index)
        elif info is None:
            yield from self.finish_stream(self.plan(index) for index in indices)
        else:  # a worker only simulates: the consumer synthesizes (finish_stream)
            for index in indices:
                yield self.plan(index)


@dataclasses.dataclass(frozen=True)
class PlannedClip:
    """An on-the-fly clip up to its sound (:meth:`OnTheFlyClips.plan`): its index and its
    :class:`synth.dataset.clip.ClipPlan` (picklable, about 0.7 MB for a clip of three objects)."""

    index: int
    plan: Any


# --- generated folders --------------------------------------------------------------------


class ClipFolder(_SampleOptions, Dataset):
    """The clips of a folder written by :func:`synth.dataset.generate.generate_dataset`.

    Reads ``manifest.jsonl`` (complete clips only, by index) at construction, and per
    sample ``audio.wav`` (soundfile), ``labels.json`` and, for the visual modalities,
    ``frames.npz`` (key ``frames``).  Item ``k`` is the ``k``-th clip of the split; its
    ``index`` is the clip's index in the folder.

    Parameters
    ----------
    root : path
        The generated folder.
    modality, materials, n_slots, normalize, duration_s, frames_per_clip, overflow, slot_order
        As :class:`OnTheFlyClips` (``duration_s`` default: each clip's own length).
    split : {'train', 'test', None}, default=None
        None: all clips; else the clips whose scene seed :func:`scene_split` puts there.
    test_fraction : float in [0, 1], default=0.05
    chain : str, path or synth.sound.chain.ChainConfig, optional
        As :class:`OnTheFlyClips` (seeded by the record's scene seed), for folders of dry clips.
    image_channels : {3, 1}, default=3
        1 for a folder rendered with ``appearance: silhouette`` (the frames' first channel).

    Attributes
    ----------
    root : Path
    records : list of dict
        The manifest records of the split, in index order.

    Raises
    ------
    synth.errors.ConfigError
        If ``root`` has no ``manifest.jsonl``.
    DataError
        If the visual stream is needed and the folder was generated without video,
        a material of the manifest is not in ``materials``, or (``overflow='error'``)
        a clip has more objects than ``n_slots``.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        modality: str = "audio",
        materials: Sequence[str] = SOUND20K_MATERIALS,
        n_slots: int = 1,
        split: str | None = None,
        test_fraction: float = DEFAULT_TEST_FRACTION,
        normalize: str = "peak",
        duration_s: float | None = None,
        frames_per_clip: int | None = None,
        overflow: str = "error",
        chain=None,
        slot_order: str = "first_impact",
        image_channels: int = 3,
    ) -> None:
        from synth.dataset.generate import read_manifest

        owner = "ClipFolder"
        self._builder = _SampleBuilder(owner, modality=modality, materials=materials, n_slots=n_slots,
                                       normalize=normalize, duration_s=duration_s, frames_per_clip=frames_per_clip,
                                       overflow=overflow, chain=chain, slot_order=slot_order,
                                       image_channels=image_channels)
        self.split = _check_choice(owner, "split", split, SPLITS)
        self.test_fraction = _check_test_fraction(owner, test_fraction)
        self.root = Path(root)
        records = read_manifest(self.root)
        for record in records:
            self._check_record(record)
        if split is not None:
            records = [r for r in records if scene_split(r["seed"], test_fraction=self.test_fraction) == split]
        self.records = records

    def _check_record(self, record: Mapping[str, Any]) -> None:
        where = f"{self.root / 'manifest.jsonl'}: clip {record.get('index')}"
        missing = [k for k in ("index", "id", "path", "seed") if k not in record]
        if missing:
            raise DataError(f"{where}: the record lacks {missing}")
        if record.get("chain") and not self._builder.chain.is_off:
            raise DataError(f"{where} already went through the recording chain {record['chain']!r} when it was "
                            f"generated; applying '{self._builder.chain.name}' again would chain it twice")
        if self._builder.needs_video and not record.get("has_video", False):
            raise DataError(f"{where} has no video (the folder was generated without video=True / --video); "
                            f"modality={self.modality!r} needs frames.npz, use modality='audio'")
        for obj in record.get("objects", ()):
            if obj.get("material") not in self.materials:
                raise DataError(f"{where}: material {obj.get('material')!r} is not in materials {self.materials}")
        n_objects = record.get("n_objects", len(record.get("objects", ())))
        if n_objects > self.n_slots and self._builder.overflow == "error":
            raise DataError(f"{where}: {n_objects} objects but n_slots={self.n_slots}; "
                            f"raise n_slots or pass overflow='truncate'")

    def __len__(self) -> int:
        return len(self.records)

    def _file(self, record: Mapping[str, Any], name: str) -> Path:
        path = self.root / record["path"] / name
        if not path.is_file():
            raise FileNotFoundError(f"{self.root}: clip {record['index']} ({record['path']}) lacks {name} ({path}); "
                                    f"the folder is incomplete -- regenerate it with resume=True")
        return path

    def __getitem__(self, k: int) -> ClipSample:
        import soundfile

        record = self.records[k]
        where = f"{self.root / record['path']}"
        audio_path = self._file(record, "audio.wav")
        labels_path = self._file(record, "labels.json")
        frames_path = self._file(record, "frames.npz") if self._builder.needs_video else None
        try:
            audio, rate = soundfile.read(str(audio_path), dtype="float32", always_2d=True)
        except Exception as exc:
            raise DataError(f"{audio_path}: cannot read audio: {exc}") from exc
        try:
            labels = json.loads(labels_path.read_text())
        except json.JSONDecodeError as exc:
            raise DataError(f"{labels_path}: not a labels file with 'objects' ({exc!r})") from exc
        frames = None
        if frames_path is not None:
            with np.load(frames_path) as archive:
                frames = _frames_of(archive, frames_path)
        return _generated_sample(self._builder, record=record, labels=labels, audio=audio, rate=rate, frames=frames,
                                 where=where, labels_where=str(labels_path))


def _frames_of(archive, where) -> np.ndarray:
    if "frames" not in archive:
        raise DataError(f"{where}: no array 'frames' (has {sorted(archive.files)})")
    return archive["frames"]


def _generated_sample(builder: _SampleBuilder, *, record: Mapping[str, Any], labels: Any, audio, rate, frames,
                      where: str, labels_where: str) -> ClipSample:
    """The sample of a generated clip (a folder's or a shard's): its manifest record, labels, audio and frames."""
    try:
        objects = labels["objects"]
        object_order = labels_object_order(labels)
    except (KeyError, TypeError) as exc:
        raise DataError(f"{labels_where}: not a labels file with 'objects' ({exc!r})") from exc
    return builder.build(audio=audio, sample_rate_hz=int(rate), objects=objects, frames=frames,
                         index=int(record["index"]), clip_id=str(record["id"]), where=where,
                         chain_seed=int(record["seed"]), object_order=object_order)


# --- webdataset shards ---------------------------------------------------------------------


def _every_shard(urls):
    yield from urls


class ShardClips(_SampleOptions, IterableDataset):
    """The clips of a webdataset export (:func:`synth.dataset.shards.export_webdataset`), streamed.

    WebDataset's own loader reads the tar shards (``webdataset.WebDataset``: the shards dealt to the nodes of
    a torchrun job with ``split_by_node`` and to the DataLoader workers with ``split_by_worker``); each sample
    becomes exactly the tensors :class:`ClipFolder` gives for the same clip.  The split is by scene seed, as
    for folders (the seeds are in the shard index, so ``len()`` needs no pass over the data).  With
    ``shuffle`` the shard order of each pass is a permutation drawn from ``SeedSequence([seed, epoch])``
    (:meth:`set_epoch`); within a shard the clips keep their order.  Training holds the split in memory
    after one streamed pass, sorted by clip index, so its batches do not depend on the worker count.

    Parameters
    ----------
    root : path
        The export's folder (``shards.json`` and the shards).
    modality, materials, n_slots, split, test_fraction, normalize, duration_s, frames_per_clip, overflow,
    chain, slot_order, image_channels
        As :class:`ClipFolder`.
    shuffle : bool, default=False
    seed, epoch : int >= 0, default=0
    split_by_node : bool, default=True
        Under torchrun, each rank streams its own shards (WebDataset's ``split_by_node``); False: every rank
        streams all of them (what training does before dealing the clips to the ranks itself).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        modality: str = "audio",
        materials: Sequence[str] = SOUND20K_MATERIALS,
        n_slots: int = 1,
        split: str | None = None,
        test_fraction: float = DEFAULT_TEST_FRACTION,
        normalize: str = "peak",
        duration_s: float | None = None,
        frames_per_clip: int | None = None,
        overflow: str = "error",
        chain=None,
        slot_order: str = "first_impact",
        image_channels: int = 3,
        shuffle: bool = False,
        seed: int = 0,
        epoch: int = 0,
        split_by_node: bool = True,
    ) -> None:
        from synth.dataset.shards import read_shard_index

        owner = "ShardClips"
        self._builder = _SampleBuilder(owner, modality=modality, materials=materials, n_slots=n_slots,
                                       normalize=normalize, duration_s=duration_s, frames_per_clip=frames_per_clip,
                                       overflow=overflow, chain=chain, slot_order=slot_order,
                                       image_channels=image_channels)
        self.split = _check_choice(owner, "split", split, SPLITS)
        self.test_fraction = _check_test_fraction(owner, test_fraction)
        self.root = Path(root)
        self.index = read_shard_index(self.root)
        for shard in self.index["shards"]:
            if not (self.root / shard["name"]).is_file():
                raise DataError(f"{self.root}: shard {shard['name']} is missing (rerun the export to finish it)")
            if self._builder.needs_video and not shard.get("include_video"):
                raise DataError(f"{self.root}: shard {shard['name']} was exported without video; modality="
                                f"{self.modality!r} needs frames")
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.epoch = int(epoch)
        self.split_by_node = bool(split_by_node)
        self._keys = {key for shard in self.index["shards"] for key, seed_ in zip(shard["clips"], shard["seeds"])
                      if self._in_split(seed_)}

    def _in_split(self, scene_seed: int) -> bool:
        return self.split is None or scene_split(int(scene_seed), test_fraction=self.test_fraction) == self.split

    def set_epoch(self, epoch: int) -> None:
        """Choose the shard order of the next pass (with ``shuffle``)."""
        if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
            raise ValueError(f"'epoch' must be an integer >= 0; got {epoch!r}")
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self._keys)

    def urls(self) -> list[str]:
        """The shard files of one pass, in order."""
        names = [str(self.root / s["name"]) for s in self.index["shards"]]
        if self.shuffle:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.epoch]))
            names = [names[int(i)] for i in rng.permutation(len(names))]
        return names

    def _sample(self, item: Mapping[str, Any]) -> ClipSample:
        import io

        import soundfile

        key = item["__key__"]
        where = f"{self.root}: clip {key} of {item.get('__url__', 'a shard')}"
        try:
            record = json.loads(item["record.json"])
            labels = json.loads(item["labels.json"])
            audio, rate = soundfile.read(io.BytesIO(item["wav"]), dtype="float32", always_2d=True)
        except (KeyError, json.JSONDecodeError, RuntimeError) as exc:
            raise DataError(f"{where}: not a complete clip ({exc!r})") from None
        for obj in labels.get("objects", ()):
            if obj.get("material") not in self.materials:
                raise DataError(f"{where}: material {obj.get('material')!r} is not in materials {self.materials}")
        frames = None
        if self._builder.needs_video:
            if "frames.npz" not in item:
                raise DataError(f"{where}: no frames.npz (the folder had no video); modality={self.modality!r}")
            with np.load(io.BytesIO(item["frames.npz"])) as archive:
                frames = _frames_of(archive, where)
        return _generated_sample(self._builder, record=record, labels=labels, audio=audio, rate=rate, frames=frames,
                                 where=where, labels_where=where)

    def __iter__(self) -> Iterator[ClipSample]:
        import webdataset

        keys = self._keys
        nodes = webdataset.split_by_node if self.split_by_node else _every_shard
        stream = webdataset.WebDataset(self.urls(), shardshuffle=False, nodesplitter=nodes,
                                       workersplitter=webdataset.split_by_worker, empty_check=False)
        for item in stream:
            if item["__key__"] in keys:
                yield self._sample(item)


# --- real recordings ----------------------------------------------------------------------


def _segment_text(clip) -> str:
    """``START-END`` of a manifest clip's segment in seconds (``END`` empty: to the end of the file)."""
    return f"{clip.start_s:g}-{'' if clip.end_s is None else f'{clip.end_s:g}'}"


class RealClipDataset(Dataset):
    """Real recordings listed in a CSV manifest (:mod:`recordings.realdata`), as audio samples.

    Audio is read at the file's own rate with :func:`recordings.realdata.read_clip_audio`
    (the manifest's segment, channels averaged) and then goes through
    :func:`prepare_audio`, like synthetic clips.

    Parameters
    ----------
    manifest : path or sequence of recordings.realdata.RealClip
        A CSV manifest (read with :func:`recordings.realdata.load_manifest`) or its clips.
    labels : sequence of str, optional
        Label classes; a sample's ``label`` indexes this list.  Default: the sorted
        distinct labels of the manifest.
    normalize : {'peak', 'none'}, default='peak'
    duration_s : float > 0, optional
        Crop / pad to this length (needed to batch clips of different lengths).
    check_audio : bool, default=True
        Passed to :func:`recordings.realdata.load_manifest`.

    Attributes
    ----------
    clips : list of RealClip
    labels : tuple of str
    """

    def __init__(
        self,
        manifest: str | Path | Sequence[Any],
        *,
        labels: Sequence[str] | None = None,
        normalize: str = "peak",
        duration_s: float | None = None,
        check_audio: bool = True,
    ) -> None:
        from recordings.realdata import RealClip, load_manifest

        owner = "RealClipDataset"
        self.normalize = _check_choice(owner, "normalize", normalize, NORMALIZATIONS)
        self.duration_s = _check_duration(owner, duration_s)
        if isinstance(manifest, (str, Path)):
            clips = load_manifest(manifest, check_audio=check_audio)
        else:
            clips = list(manifest)
            bad = [type(c).__name__ for c in clips if not isinstance(c, RealClip)]
            if bad:
                raise TypeError(f"The 'manifest' parameter of {owner} must be a CSV path or RealClips; got {bad[0]}")
        if not clips:
            source = f"the manifest {manifest}" if isinstance(manifest, (str, Path)) else "the given sequence"
            raise DataError(f"{owner}: {source} holds no clips")
        self.clips = clips
        self.labels = (
            tuple(sorted({c.label for c in clips})) if labels is None else _check_names(owner, "labels", labels)
        )
        self._lookup = {name: i for i, name in enumerate(self.labels)}
        for clip in clips:
            if clip.label not in self._lookup:
                raise DataError(f"{clip.where()}: label {clip.label!r} is not in labels {self.labels}")

    def __len__(self) -> int:
        return len(self.clips)

    def _clip_id(self, clip) -> str:
        base = clip.manifest_path.parent if clip.manifest_path is not None else None
        try:
            name = str(clip.path.relative_to(base)) if base is not None else str(clip.path)
        except ValueError:
            name = str(clip.path)
        if clip.start_s or clip.end_s is not None:
            name = f"{name}#{_segment_text(clip)}"
        return name

    def __getitem__(self, k: int) -> RealClipSample:
        from recordings.realdata import read_clip_audio

        clip = self.clips[k]
        samples, rate = read_clip_audio(clip)
        try:
            audio = prepare_audio(samples, sample_rate_hz=rate, normalize=self.normalize, duration_s=self.duration_s)
        except DataError as exc:
            raise DataError(f"{clip.where()}: {exc}") from None
        return {
            "audio": audio,
            "label": torch.tensor(self._lookup[clip.label], dtype=torch.int64),
            "group": clip.group or "",
            "index": int(k),
            "clip_id": self._clip_id(clip),
        }


class ManifestClips(_SampleOptions, Dataset):
    """Real clips of a CSV manifest (:mod:`recordings.realdata`) as training samples: one object per clip.

    The training source for real recordings or videos (``audible-shapes train CONFIG --data manifest:PATH``): a
    clip's ``label`` is its object's material, the nine attribute columns (0/1, optional) its shape attributes,
    and its ``video`` column (optional) the video whose frames the visual stream sees (the manifest's segment
    ``start_s .. end_s``, scaled to ``video_resolution`` by PyAV, then as :func:`prepare_image`).  Samples follow
    :class:`ClipSample` with one slot.  The split is by ``group`` (:func:`group_split`; a clip without a group is
    its own group, named by its path and segment), so the clips of one video or object stay on one side.

    Parameters
    ----------
    manifest : path
    modality, normalize, duration_s, frames_per_clip
        As :class:`OnTheFlyClips`; ``'visual'`` and ``'av'`` need a ``video`` cell on every row.
    materials : sequence of str, optional
        The material classes (a sample's ``material`` indexes them).  Default: the manifest's sorted labels.
    split : {'train', 'test', None}, default=None
    test_fraction : float in [0, 1], default=0.05
    video_resolution : (width, height), default=(224, 224)
    attributes_required : bool, default=False
        Refuse a manifest without all nine attribute columns filled (the attributes task); else missing
        attributes are 0.
    silhouettes : str or recordings.silhouettes.SilhouetteOptions, optional
        Give the visual stream object silhouettes instead of the frames (the paper's Sec. 7.2): OpenCV
        background subtraction (``'mog2'``, ``'knn'`` or the options) on the video at its own resolution, then
        scaled to ``video_resolution``; one channel.  A ``background`` cell (an image or a video of the empty
        scene, a clean plate) primes the background model; without one it learns from the clip itself
        (:func:`recordings.silhouettes.extract_silhouettes`).

    Raises
    ------
    DataError
        For a label not in ``materials``, a row without ``video`` under a visual modality, or missing
        attributes with ``attributes_required``; the message names the manifest row.
    """

    def __init__(
        self,
        manifest: str | Path,
        *,
        modality: str = "audio",
        materials: Sequence[str] | None = None,
        split: str | None = None,
        test_fraction: float = DEFAULT_TEST_FRACTION,
        normalize: str = "peak",
        duration_s: float | None = None,
        frames_per_clip: int | None = None,
        video_resolution: Sequence[int] = (224, 224),
        attributes_required: bool = False,
        silhouettes=None,
    ) -> None:
        from recordings.realdata import load_manifest
        from recordings.silhouettes import SilhouetteOptions

        owner = "ManifestClips"
        clips = load_manifest(manifest)
        if not clips:
            raise DataError(f"{owner}: the manifest {manifest} holds no clips")
        if materials is None:
            materials = sorted({c.label for c in clips})
        if isinstance(silhouettes, str):
            try:
                silhouettes = SilhouetteOptions(method=silhouettes)
            except ValueError as exc:
                raise DataError(f"{owner}: {exc}") from None
        elif silhouettes is not None and not isinstance(silhouettes, SilhouetteOptions):
            raise TypeError(f"The 'silhouettes' parameter of {owner} must be a method name or SilhouetteOptions; "
                            f"got {type(silhouettes).__name__} instead.")
        self.silhouettes = silhouettes
        self._builder = _SampleBuilder(owner, modality=modality, materials=materials, n_slots=1, normalize=normalize,
                                       duration_s=duration_s, frames_per_clip=frames_per_clip, overflow="error",
                                       image_channels=1 if silhouettes is not None else 3)
        self.split = _check_choice(owner, "split", split, SPLITS)
        self.test_fraction = _check_test_fraction(owner, test_fraction)
        resolution = tuple(int(v) for v in video_resolution)
        if len(resolution) != 2 or min(resolution) < 1:
            raise ValueError(f"The 'video_resolution' parameter of {owner} must be (width, height) >= 1; "
                             f"got {video_resolution!r} instead.")
        self.video_resolution = resolution
        for clip in clips:
            if clip.label not in self.materials:
                raise DataError(f"{clip.where()}: label {clip.label!r} is not in materials {self.materials}")
            if self._builder.needs_video and not clip.extra.get("video"):
                raise DataError(f"{clip.where()}: no 'video' cell, and modality={self.modality!r} needs frames")
            missing = [a for a in ATTRIBUTE_NAMES if a not in clip.extra]
            if attributes_required and missing:
                raise DataError(f"{clip.where()}: the attributes task needs the attribute column(s) {missing}")
        self.manifest = Path(manifest)
        self.clips = [c for c in clips if split is None
                      or group_split(self._group(c), test_fraction=self.test_fraction) == split]

    @staticmethod
    def _group(clip) -> str:
        if clip.group:
            return clip.group
        return f"{clip.path}#{_segment_text(clip)}"

    def __len__(self) -> int:
        return len(self.clips)

    @staticmethod
    def _decode(clip, path, *, size, start_s=0.0, end_s=None) -> np.ndarray:
        import av

        frames = []
        scale = {} if size is None else {"width": size[0], "height": size[1]}
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                for frame in container.decode(stream):
                    t = float(frame.time) if frame.time is not None else 0.0
                    if t < start_s - 1e-9 or (end_s is not None and t >= end_s):
                        continue
                    frames.append(frame.to_ndarray(format="rgb24", **scale))
        except (av.error.FFmpegError, OSError) as exc:
            raise DataError(f"{clip.where()}: cannot read the video {path}: {exc}") from exc
        if not frames:
            raise DataError(f"{clip.where()}: the video {path} has no frame in the clip's segment")
        return np.stack(frames)

    def _frames(self, clip) -> np.ndarray:
        if self.silhouettes is None:
            return self._decode(clip, clip.extra["video"], size=self.video_resolution, start_s=clip.start_s,
                                end_s=clip.end_s)
        from recordings.silhouettes import extract_silhouettes

        frames = self._decode(clip, clip.extra["video"], size=None, start_s=clip.start_s, end_s=clip.end_s)
        plate = None
        if clip.extra.get("background"):
            plate = self._decode(clip, clip.extra["background"], size=(frames.shape[2], frames.shape[1]))
        try:
            return extract_silhouettes(frames, background=plate, options=self.silhouettes,
                                       output_size=self.video_resolution)
        except ValueError as exc:
            raise DataError(f"{clip.where()}: {exc}") from None

    def __getitem__(self, k: int) -> ClipSample:
        from recordings.realdata import read_clip_audio

        clip = self.clips[k]
        samples, rate = read_clip_audio(clip)
        frames = self._frames(clip) if self._builder.needs_video else None
        objects = [{"material": clip.label, "attributes": {a: clip.extra.get(a) == "1" for a in ATTRIBUTE_NAMES}}]
        return self._builder.build(audio=samples, sample_rate_hz=int(rate), objects=objects, frames=frames,
                                   index=int(k), clip_id=f"{clip.path.name}#{clip.row}", where=clip.where())


# --- clip sources for feature extraction -------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ClipSet:
    """Clips with labels, ready to extract.

    Attributes
    ----------
    dataset : ClipFolder or RealClipDataset
        Items hold ``audio`` (22,050 Hz, peak-normalized) and ``clip_id``.
    labels : ndarray of shape (n,) int64
        Indices into ``label_names``.
    label_names : tuple of str
    groups : ndarray of shape (n,) str, or None
        None when the source has no groups.
    clip_ids : ndarray of shape (n,) str
    source : Path
    kind : {'generated', 'manifest'}
    sources : ndarray of shape (n,) str, or None
        Each clip's recording chain (the manifest's ``source`` column), for leave-one-source-out
        evaluation; None when the manifest has no such column.
    """

    dataset: Any
    labels: np.ndarray
    label_names: tuple[str, ...]
    groups: np.ndarray | None
    clip_ids: np.ndarray
    source: Path
    kind: str
    sources: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.labels)


def _source_kind(source: Path) -> tuple[str, Path]:
    if source.is_dir():
        if (source / "manifest.jsonl").is_file():
            return "generated", source
        if (source / "manifest.csv").is_file():
            return "manifest", source / "manifest.csv"
        raise FeatureError(
            f"{source} is a folder with neither manifest.jsonl (a generated data set) nor manifest.csv (real clips)"
        )
    if source.is_file():
        if source.name == "manifest.jsonl":
            return "generated", source.parent
        if source.suffix.lower() == ".csv":
            return "manifest", source
        raise FeatureError(f"{source} is neither a CSV manifest nor a generated folder's manifest.jsonl")
    raise FileNotFoundError(f"clip source not found: {source}")


def open_clips(
    source: str | Path,
    *,
    duration_s: float | None = None,
    normalize: str = "peak",
    check_audio: bool = True,
) -> ClipSet:
    """Open a generated folder or a real-clip manifest as a :class:`ClipSet`.

    Parameters
    ----------
    source : path
        A folder with ``manifest.jsonl`` (generated) or ``manifest.csv``, a CSV
        manifest, or a ``manifest.jsonl`` file.
    duration_s : float > 0, optional
        Crop / zero-pad every clip to this length; default: each clip's own length.
    normalize : {'peak', 'none'}, default='peak'
        As :func:`av_models.data.prepare_audio` (peak is what the networks train on).
    check_audio : bool, default=True
        Open each real clip's header when the manifest is read.

    Raises
    ------
    FileNotFoundError
        ``source`` does not exist.
    FeatureError
        An unrecognized source, or one without clips.
    recordings.realdata.ManifestError, av_models.data.DataError
        A bad manifest row or record (the message names the row).
    """
    from recordings.realdata import load_manifest

    kind, path = _source_kind(Path(source))
    if kind == "manifest":
        clips = load_manifest(path, check_audio=check_audio)
        if not clips:
            raise FeatureError(f"{path} holds no clips (a header without rows)")
        dataset = RealClipDataset(clips, normalize=normalize, duration_s=duration_s)
        lookup = {name: i for i, name in enumerate(dataset.labels)}
        labels = np.array([lookup[c.label] for c in clips], dtype=np.int64)
        names = [c.group or "" for c in clips]
        groups = None if not any(names) else np.array(
            [g if g else f"(no group) row {c.row}" for g, c in zip(names, clips)], dtype=str
        )
        ids = np.array([dataset._clip_id(c) for c in clips], dtype=str)
        origins = [c.extra.get("source", "") for c in clips]
        sources = None if not any(origins) else np.array([o or "(no source)" for o in origins], dtype=str)
        return ClipSet(dataset, labels, tuple(dataset.labels), groups, ids, path, kind, sources)

    from synth.dataset.generate import read_manifest  # noqa: I001 (the generator only for generated folders)

    records = read_manifest(path)
    if not records:
        raise FeatureError(f"{path} holds no complete clips (manifest.jsonl is empty)")
    missing = [r.get("index") for r in records if not r.get("objects")]
    if missing:
        raise FeatureError(f"{path}: clip(s) {missing[:8]} have no objects, so no material label")
    materials = tuple(sorted({r["objects"][0]["material"] for r in records}))
    dataset = ClipFolder(path, materials=tuple(sorted({o["material"] for r in records for o in r["objects"]})),
                         n_slots=1, overflow="truncate", normalize=normalize, duration_s=duration_s)
    lookup = {name: i for i, name in enumerate(materials)}
    labels = np.array([lookup[r["objects"][0]["material"]] for r in dataset.records], dtype=np.int64)
    ids = np.array([str(r["id"]) for r in dataset.records], dtype=str)
    return ClipSet(dataset, labels, materials, None, ids, path, kind)
