"""Feature extraction for transfer (Zhang et al. 2017, Sec. 7.1: "we extract features
from middle layers of the network, and apply a linear SVM").

:func:`extract_features` runs a model under ``eval()`` and ``torch.no_grad()`` and
returns one row per sample. Conv layers of SoundNet-8 are ``(n, channels, time)``
and are pooled over time:

* ``'max'`` (default) -- the same pooling as the 1,024-d embedding the network is
  trained with, so ``layer='conv7'`` gives exactly that embedding;
* ``'mean'`` -- average over time;
* ``'mean_max'`` -- both, concatenated as ``[mean, max]`` (``2 * channels`` columns).

Layer names: for :class:`~av_models.soundnet.SoundNet8` any of its
``layer_names`` or ``'embedding'``; for :class:`~av_models.visual.VisualStream`
``'embedding'``; for :class:`~av_models.two_stream.TwoStreamNet` ``'fused'``,
``'audio.<soundnet layer>'``, ``'audio.embedding'`` or ``'visual.embedding'``.

:func:`extract_soundnet_layers` returns several SoundNet-8 layers from one forward
pass (what the linear-SVM transfer compares: conv5, conv6, conv7), and
:func:`mfcc_features` is the hand-designed baseline of Figures 8 and 9 (MFCC
statistics, Davis and Mermelstein 1980), with the settings of :data:`MFCC_SETTINGS`.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from .soundnet import SoundNet8
from .two_stream import TwoStreamNet
from .visual import VisualStream

__all__ = [
    "TIME_POOLINGS",
    "MFCC_SETTINGS",
    "extract_features",
    "extract_soundnet_layers",
    "mfcc_features",
    "mfcc_description",
    "pool_time",
]

TIME_POOLINGS = ("max", "mean", "mean_max")

#: MFCC baseline settings (torchaudio.transforms.MFCC at SoundNet's 22,050 Hz). The usual
#: speech front end (Davis and Mermelstein 1980; HTK): 13 coefficients of a 40-band HTK
#: mel spectrogram, 25 ms Hann windows every 10 ms (551 and 220 samples), zero-padded to
#: 1,024-point FFTs, 0 Hz to Nyquist; torchaudio takes the power spectrum in dB with an
#: 80 dB floor below each clip's peak, then an orthonormal DCT-II.
MFCC_SETTINGS: Mapping[str, Any] = {
    "sample_rate_hz": 22_050,
    "n_mfcc": 13,
    "n_mels": 40,
    "win_length": 551,  # 25.0 ms at 22,050 Hz
    "hop_length": 220,  # 10.0 ms
    "n_fft": 1024,
    "window": "hann",
    "f_min_hz": 0.0,
    "f_max_hz": 11_025.0,
    "top_db": 80.0,
    "center": True,
}


def pool_time(features: torch.Tensor, *, time_pooling: str = "max") -> torch.Tensor:
    """``(n, channels, time)`` -> ``(n, channels)`` (or ``(n, 2 channels)`` for 'mean_max')."""
    if time_pooling not in TIME_POOLINGS:
        raise ValueError(f"'time_pooling' must be one of {TIME_POOLINGS}; got {time_pooling!r}")
    if features.ndim != 3:
        raise ValueError(f"features to pool must be (n, channels, time); got shape {tuple(features.shape)}")
    if time_pooling == "max":
        return features.amax(dim=-1)
    if time_pooling == "mean":
        return features.mean(dim=-1)
    return torch.cat([features.mean(dim=-1), features.amax(dim=-1)], dim=1)


def _as_tensor(value: Any, *, name: str, like: nn.Module) -> torch.Tensor:
    """Array-like to a tensor on ``like``'s device and floating dtype."""
    parameter = next(like.parameters())
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(np.ascontiguousarray(value))
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"'{name}' must be a torch.Tensor or numpy array; got {type(value).__name__}")
    return value.to(device=parameter.device, dtype=parameter.dtype)


def _soundnet_rows(model: SoundNet8, audio: torch.Tensor, layer: str, time_pooling: str) -> torch.Tensor:
    if layer == "embedding":
        return model(audio)
    if layer not in model.layer_names:
        raise ValueError(
            f"unknown layer {layer!r} for SoundNet8; known layers: embedding, {', '.join(model.layer_names)}"
        )
    return pool_time(model.features(audio, layers=(layer,))[layer], time_pooling=time_pooling)


def _rows(model: nn.Module, batch: Any, layer: str, time_pooling: str) -> torch.Tensor:
    if isinstance(model, SoundNet8):
        return _soundnet_rows(model, _as_tensor(batch, name="batch", like=model), layer, time_pooling)
    if isinstance(model, VisualStream):
        if layer != "embedding":
            raise ValueError(f"unknown layer {layer!r} for VisualStream; known layers: embedding")
        return model(_as_tensor(batch, name="batch", like=model))
    if isinstance(model, TwoStreamNet):
        if not isinstance(batch, Mapping):
            raise ValueError("'batch' for a TwoStreamNet must be a mapping with 'audio' and/or 'image'")
        audio = batch.get("audio")
        image = batch.get("image")
        audio = None if audio is None else _as_tensor(audio, name="batch['audio']", like=model)
        image = None if image is None else _as_tensor(image, name="batch['image']", like=model)
        if layer == "fused":
            return model.embed(audio=audio, image=image)
        stream, _, sublayer = layer.partition(".")
        if stream == "audio" and model.audio_stream is not None:
            if audio is None:
                raise ValueError(f"layer {layer!r} needs batch['audio']; got None")
            return _soundnet_rows(model.audio_stream, audio, sublayer, time_pooling)
        if stream == "visual" and model.visual_stream is not None and sublayer == "embedding":
            if image is None:
                raise ValueError(f"layer {layer!r} needs batch['image']; got None")
            return model.visual_stream(image)
        known = ["fused"]
        if model.audio_stream is not None:
            known += ["audio.embedding"] + [f"audio.{name}" for name in model.audio_stream.layer_names]
        if model.visual_stream is not None:
            known.append("visual.embedding")
        raise ValueError(f"unknown layer {layer!r} for TwoStreamNet(modality={model.modality!r}); known: {', '.join(known)}")
    raise NotImplementedError(f"extract_features supports SoundNet8, VisualStream and TwoStreamNet; got {type(model).__name__}")


def _batch_length(batch: Any) -> int:
    if isinstance(batch, Mapping):
        lengths = {len(value) for value in batch.values() if value is not None}
        if len(lengths) != 1:
            raise ValueError(f"all entries of 'batch' must have the same number of samples; got lengths {sorted(lengths)}")
        return lengths.pop()
    return len(batch)


def _slice(batch: Any, start: int, stop: int) -> Any:
    if isinstance(batch, Mapping):
        return {key: (None if value is None else value[start:stop]) for key, value in batch.items()}
    return batch[start:stop]


def extract_features(
    model: nn.Module,
    batch: Any,
    *,
    layer: str,
    time_pooling: str = "max",
    batch_size: int | None = None,
) -> np.ndarray:
    """One feature row per sample from ``layer`` of ``model``.

    Parameters
    ----------
    model : SoundNet8, VisualStream or TwoStreamNet
        Run in eval mode without gradients; every submodule's training flag is
        restored afterwards.
    batch : Tensor or ndarray, or mapping with 'audio' and/or 'image'
        Audio ``(n, samples)`` at 22,050 Hz in [-1, 1], images ``(n, C, H, W)`` or
        ``(n, K, C, H, W)``; a mapping for a TwoStreamNet. Cast to the model's
        device and dtype.
    layer : str
        See the module docstring.
    time_pooling : {'max', 'mean', 'mean_max'}, default='max'
        Pooling over time of conv layers; ignored for embeddings.
    batch_size : int >= 1, optional
        Run in chunks of this many samples (default: all at once).

    Returns
    -------
    ndarray of shape (n, d), float32 for a float32 model
    """
    if time_pooling not in TIME_POOLINGS:
        raise ValueError(f"'time_pooling' must be one of {TIME_POOLINGS}; got {time_pooling!r}")
    if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"'batch_size' must be an integer >= 1 or None; got {batch_size!r}")
    n = _batch_length(batch)
    if n == 0:
        raise ValueError("'batch' is empty")
    step = n if batch_size is None else batch_size
    training_flags = {module: module.training for module in model.modules()}
    model.eval()
    try:
        with torch.no_grad():
            rows = [_rows(model, _slice(batch, start, start + step), layer, time_pooling) for start in range(0, n, step)]
    finally:
        for module, flag in training_flags.items():
            module.training = flag
    return torch.cat(rows, dim=0).cpu().numpy()


def _soundnet_of(model: nn.Module) -> SoundNet8:
    if isinstance(model, SoundNet8):
        return model
    if isinstance(model, TwoStreamNet):
        if model.audio_stream is None:
            raise ValueError(
                f"TwoStreamNet(modality={model.modality!r}) has no audio stream; SoundNet-8 layers need "
                "modality 'audio' or 'av'"
            )
        return model.audio_stream
    raise NotImplementedError(
        f"extract_soundnet_layers supports SoundNet8 and TwoStreamNet; got {type(model).__name__}"
    )


def extract_soundnet_layers(
    model: nn.Module,
    audio: Any,
    *,
    layers: Sequence[str] = ("conv5", "conv6", "conv7"),
    time_pooling: str = "max",
) -> dict[str, np.ndarray]:
    """Several SoundNet-8 layers from one forward pass, each pooled over time.

    Parameters
    ----------
    model : SoundNet8, or TwoStreamNet with an audio stream
        Run in eval mode without gradients; training flags are restored afterwards.
    audio : Tensor or ndarray of shape (n, samples) or (n, 1, samples)
        22,050 Hz audio in [-1, 1] (clips of one length; batch clips of different
        lengths one at a time, since zero padding changes the mean over time).
    layers : sequence of str, default=('conv5', 'conv6', 'conv7')
        Names in ``SoundNet8.layer_names`` (``convN``, ``poolN``).
    time_pooling : {'max', 'mean', 'mean_max'}, default='max'

    Returns
    -------
    dict of str to ndarray of shape (n, channels) (``2 * channels`` for 'mean_max')
        In the order of ``layers``. conv5 has 256 channels, conv6 512, conv7 1,024.
    """
    if time_pooling not in TIME_POOLINGS:
        raise ValueError(f"'time_pooling' must be one of {TIME_POOLINGS}; got {time_pooling!r}")
    if isinstance(layers, str):
        layers = (layers,)
    layers = tuple(layers)
    net = _soundnet_of(model)
    unknown = [name for name in layers if name not in net.layer_names]
    if unknown or not layers:
        raise ValueError(f"unknown SoundNet-8 layer(s) {list(layers)!r}; known layers: {', '.join(net.layer_names)}")
    tensor = _as_tensor(audio, name="audio", like=net)
    training_flags = {module: module.training for module in net.modules()}
    net.eval()
    try:
        with torch.no_grad():
            outputs = net.features(tensor, layers=layers)
            return {name: pool_time(outputs[name], time_pooling=time_pooling).cpu().numpy() for name in layers}
    finally:
        for module, flag in training_flags.items():
            module.training = flag


_MFCC_TRANSFORMS: dict[tuple, nn.Module] = {}


def _mfcc_transform(sample_rate_hz: int, n_mfcc: int) -> nn.Module:
    key = (sample_rate_hz, n_mfcc)
    if key not in _MFCC_TRANSFORMS:
        import torchaudio

        s = MFCC_SETTINGS
        _MFCC_TRANSFORMS[key] = torchaudio.transforms.MFCC(
            sample_rate=sample_rate_hz,
            n_mfcc=n_mfcc,
            dct_type=2,
            norm="ortho",
            log_mels=False,
            melkwargs={
                "n_fft": s["n_fft"],
                "win_length": s["win_length"],
                "hop_length": s["hop_length"],
                "n_mels": s["n_mels"],
                "f_min": s["f_min_hz"],
                "f_max": sample_rate_hz / 2,
                "window_fn": torch.hann_window,
                "center": s["center"],
                "mel_scale": "htk",
            },
        )
    return _MFCC_TRANSFORMS[key]


def mfcc_description(*, n_mfcc: int | None = None) -> str:
    """One line stating the MFCC baseline's settings (for reports)."""
    s = MFCC_SETTINGS
    n = s["n_mfcc"] if n_mfcc is None else n_mfcc
    return (
        f"MFCC: {n} coefficients (DCT-II of a {s['n_mels']}-band mel power spectrum in dB, "
        f"{s['top_db']:g} dB floor), {1000 * s['win_length'] / s['sample_rate_hz']:.1f} ms Hann window, "
        f"{1000 * s['hop_length'] / s['sample_rate_hz']:.1f} ms hop, {s['n_fft']}-point FFT at "
        f"{s['sample_rate_hz']} Hz; mean and standard deviation over time ({2 * n} dims)"
    )


def mfcc_features(audio: Any, *, sample_rate_hz: int = 22_050, n_mfcc: int | None = None) -> np.ndarray:
    """MFCC statistics: per clip, the mean then the standard deviation over time of each coefficient.

    Settings: :data:`MFCC_SETTINGS` (13 coefficients, 40 mel bands, 25 ms Hann window,
    10 ms hop, 1,024-point FFT) through ``torchaudio.transforms.MFCC``. The window and
    hop are fixed in samples at 22,050 Hz (551 and 220); the dB floor is taken per
    clip, so a clip's features do not depend on the rest of its batch. The standard
    deviation is the population one (divisor = number of frames).

    Parameters
    ----------
    audio : Tensor or ndarray of shape (n, samples) or (n, 1, samples)
        Float audio in [-1, 1]. Clips shorter than the FFT (1,024 samples) are
        zero-padded at the end to it (reflect padding of the centred frames needs it).
    sample_rate_hz : int > 0, default=22050
    n_mfcc : int >= 1, optional
        Default ``MFCC_SETTINGS['n_mfcc']`` (13); at most ``n_mels`` (40).

    Returns
    -------
    ndarray of shape (n, 2 * n_mfcc), float32
        Columns ``[mean_0 .. mean_{n_mfcc-1}, std_0 .. std_{n_mfcc-1}]``.
    """
    if isinstance(audio, np.ndarray):
        audio = torch.from_numpy(np.ascontiguousarray(audio))
    if not isinstance(audio, torch.Tensor):
        raise TypeError(f"'audio' must be a torch.Tensor or numpy array; got {type(audio).__name__}")
    if audio.ndim == 3 and audio.shape[1] == 1:
        audio = audio[:, 0]
    if audio.ndim != 2:
        raise ValueError(f"'audio' must have shape (n, samples) or (n, 1, samples); got shape {tuple(audio.shape)}")
    if audio.shape[0] == 0 or audio.shape[1] == 0:
        raise ValueError(f"'audio' is empty; got shape {tuple(audio.shape)}")
    if isinstance(sample_rate_hz, bool) or not isinstance(sample_rate_hz, int) or sample_rate_hz <= 0:
        raise ValueError(f"'sample_rate_hz' must be an integer > 0; got {sample_rate_hz!r}")
    n_mfcc = MFCC_SETTINGS["n_mfcc"] if n_mfcc is None else n_mfcc
    if isinstance(n_mfcc, bool) or not isinstance(n_mfcc, int) or not 1 <= n_mfcc <= MFCC_SETTINGS["n_mels"]:
        raise ValueError(f"'n_mfcc' must be an integer in [1, {MFCC_SETTINGS['n_mels']}]; got {n_mfcc!r}")
    audio = audio.detach().to(device="cpu", dtype=torch.float32)
    if not bool(torch.isfinite(audio).all()):
        raise ValueError("'audio' contains NaN or infinite values")
    if audio.shape[1] < MFCC_SETTINGS["n_fft"]:
        audio = torch.nn.functional.pad(audio, (0, MFCC_SETTINGS["n_fft"] - audio.shape[1]))
    with torch.no_grad():
        # (n, 1, samples) -> (n, 1, n_mfcc, frames): with a channel axis the 80 dB floor is per clip.
        coefficients = _mfcc_transform(sample_rate_hz, n_mfcc)(audio.unsqueeze(1))[:, 0]
        stats = torch.cat([coefficients.mean(dim=-1), coefficients.std(dim=-1, correction=0)], dim=1)
    return stats.numpy().astype(np.float32, copy=False)
