"""The two-stream network of Zhang et al. (ICCV 2017, Sec. 6.2, Fig. 6).

Auditory stream: SoundNet-8 on raw audio, 1,024-d (conv7 pooled over time), or
(``audio_model='logmel_cnn'``) the log-mel 2-D CNN of :mod:`.logmel`, 256-d.
Visual stream: ResNet-18 on an image, 512-d. For ``modality='av'`` the two are
concatenated ("a latent vector of dimension 1,536"); ``'audio'`` and ``'visual'``
use one stream. One linear head maps the latent vector to ``n_slots`` outputs
per task -- "n k-dim vectors" for material (cross-entropy) or "n 9-dim vectors"
for shape attributes (binary cross-entropy) -- with ``n`` fixed to ``n_slots`` and
absent objects masked in :mod:`av_models.losses`.  Optional auxiliary heads
(``aux_heads``, :mod:`av_models.aux_targets`) predict more targets from the same
latent vector.

The paper trains everything from scratch with SGD (lr 0.001, momentum 0.9,
batch 16); training lives outside this module.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar

import torch
from torch import nn

from .checkpoint import build_with_weights
from .aux_targets import AUX_TARGETS, PER_SLOT_TARGETS
from .logmel import LogMelCNN
from .losses import masked_attribute_loss, masked_material_loss
from .registry import register_model
from .soundnet import DEFAULT_INPUT_SCALE, TEMPORAL_POOLINGS, SoundNet8
from .visual import FRAME_POOLINGS, VISUAL_EMBEDDING_DIM, VisualStream

__all__ = ["MODALITIES", "TASKS", "AUDIO_MODELS", "N_SHAPE_ATTRIBUTES", "TwoStreamNet", "two_stream_net"]

MODALITIES = ("audio", "visual", "av")
TASKS = ("material", "attributes")
#: The auditory streams: SoundNet-8 on the waveform (the paper's), a 2-D CNN on the log-mel spectrogram.
AUDIO_MODELS = ("soundnet8", "logmel_cnn")

#: Shape attributes of Sound-20K and Physics 101 (Zhang et al. 2017, Sec. 5 and Table 1):
#: plane, non-plane, cylinder, rough, empty, hole, thin, symmetric, cubic.
N_SHAPE_ATTRIBUTES = 9


def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"'{name}' must be an integer >= 1; got {value!r}")
    return value


class TwoStreamNet(nn.Module):
    """Audio, visual or audio-visual network with per-slot outputs.

    Parameters
    ----------
    modality : {'audio', 'visual', 'av'}, default='av'
    task : {'material', 'attributes'}, default='material'
    n_slots : int >= 1, default=1
        Objects predicted per scene (the paper's ``n``); scenes with fewer objects
        mask the rest in the loss.
    n_classes : int >= 2, required for ``task='material'``
        Material types (the paper's ``k``; 7 for Sound-20K, chance 14.3 %).
    n_attributes : int >= 1, default=9
        Binary shape attributes for ``task='attributes'``.
    visual_in_channels : int, default=3
        3 for RGB frames, 1 for silhouettes (Sec. 7.2).
    frame_pooling : {'mean', 'max'}, default='mean'
        Pooling of K frames' visual embeddings.
    audio_input_scale : float, default=256.0
        See :class:`~av_models.soundnet.SoundNet8` (``input_scale``).
    audio_temporal_pooling : {'max', 'mean'}, default='max'
        See :class:`~av_models.soundnet.SoundNet8` (``temporal_pooling``).
    audio_short_clip : {'pad', 'raise'}, default='pad'
        See :class:`~av_models.soundnet.SoundNet8` (``short_clip``).
    audio_model : {'soundnet8', 'logmel_cnn'}, default='soundnet8'
        The auditory stream: :class:`~av_models.soundnet.SoundNet8` (1,024-d) or
        :class:`~av_models.logmel.LogMelCNN` (256-d; ``audio_input_scale`` does not apply).
    aux_heads : sequence of str, default=()
        Auxiliary heads (:data:`av_models.aux_targets.AUX_TARGETS`: ``decay``, ``centroid``,
        ``attributes``), each a linear layer on the fused vector, built after ``head`` (so
        without them the network and its initialization are exactly as before).

    Shapes
    ------
    audio : ``(batch, samples)`` or ``(batch, 1, samples)``, 22,050 Hz, in [-1, 1]
    image : ``(batch, C, H, W)`` or ``(batch, K, C, H, W)``
    output : ``(batch, n_slots, n_classes)`` or ``(batch, n_slots, n_attributes)`` logits

    Attributes
    ----------
    audio_stream : SoundNet8 or None
        Built without the conv8 heads, which the embedding never uses.
    visual_stream : VisualStream or None
    head : nn.Linear
        ``fused_dim`` -> ``n_slots * n_outputs``.
    aux : nn.ModuleDict or None
        The auxiliary heads by name (None without them).
    """

    model_name: ClassVar[str] = "two_stream_net"
    free_kwargs: ClassVar[frozenset[str]] = frozenset({"audio_short_clip"})

    def __init__(
        self,
        *,
        modality: str = "av",
        task: str = "material",
        n_slots: int = 1,
        n_classes: int | None = None,
        n_attributes: int = N_SHAPE_ATTRIBUTES,
        visual_in_channels: int = 3,
        frame_pooling: str = "mean",
        audio_input_scale: float = DEFAULT_INPUT_SCALE,
        audio_temporal_pooling: str = "max",
        audio_short_clip: str = "pad",
        audio_model: str = "soundnet8",
        aux_heads: tuple[str, ...] | list[str] = (),
    ) -> None:
        super().__init__()
        if modality not in MODALITIES:
            raise ValueError(f"'modality' must be one of {MODALITIES}; got {modality!r}")
        if task not in TASKS:
            raise ValueError(f"'task' must be one of {TASKS}; got {task!r}")
        self.modality = modality
        self.task = task
        self.n_slots = _check_count("n_slots", n_slots)
        if frame_pooling not in FRAME_POOLINGS:  # checked even when no visual stream is built
            raise ValueError(f"'frame_pooling' must be one of {FRAME_POOLINGS}; got {frame_pooling!r}")
        if audio_temporal_pooling not in TEMPORAL_POOLINGS:
            raise ValueError(
                f"'audio_temporal_pooling' must be one of {TEMPORAL_POOLINGS}; got {audio_temporal_pooling!r}"
            )
        if audio_model not in AUDIO_MODELS:
            raise ValueError(f"'audio_model' must be one of {AUDIO_MODELS}; got {audio_model!r}")
        aux_heads = tuple(aux_heads)
        unknown = [name for name in aux_heads if name not in AUX_TARGETS]
        if unknown or len(set(aux_heads)) != len(aux_heads):
            raise ValueError(f"'aux_heads' must be distinct names of {tuple(AUX_TARGETS)}; got {list(aux_heads)!r}")
        if "attributes" in aux_heads and task == "attributes":
            raise ValueError("'aux_heads' cannot hold 'attributes' with task='attributes' (they are the task's targets)")
        if task == "material":
            if n_classes is None:
                raise ValueError("'n_classes' is required for task='material' (the number of material types); got None")
            if isinstance(n_classes, bool) or not isinstance(n_classes, int) or n_classes < 2:
                raise ValueError(f"'n_classes' must be an integer >= 2; got {n_classes!r}")
            self.n_outputs = n_classes
        else:
            if n_classes is not None:
                raise ValueError(f"'n_classes' applies only to task='material'; got n_classes={n_classes!r} with task='attributes'")
            self.n_outputs = _check_count("n_attributes", n_attributes)
        self.n_classes = n_classes
        self.n_attributes = n_attributes
        self.visual_in_channels = visual_in_channels
        self.frame_pooling = frame_pooling
        self.audio_input_scale = audio_input_scale
        self.audio_temporal_pooling = audio_temporal_pooling
        self.audio_short_clip = audio_short_clip
        self.audio_model = audio_model
        self.aux_heads = aux_heads

        self.audio_stream: SoundNet8 | LogMelCNN | None = None
        if modality in ("audio", "av"):
            if audio_model == "logmel_cnn":
                self.audio_stream = LogMelCNN(temporal_pooling=audio_temporal_pooling, short_clip=audio_short_clip)
            else:
                self.audio_stream = SoundNet8(
                    input_scale=audio_input_scale,
                    temporal_pooling=audio_temporal_pooling,
                    short_clip=audio_short_clip,
                    include_conv8=False,
                )
        self.visual_stream = (
            VisualStream(in_channels=visual_in_channels, frame_pooling=frame_pooling)
            if modality in ("visual", "av")
            else None
        )
        self.fused_dim = (self.audio_stream.embedding_dim if self.audio_stream is not None else 0) + (
            VISUAL_EMBEDDING_DIM if self.visual_stream is not None else 0
        )
        self.head = nn.Linear(self.fused_dim, self.n_slots * self.n_outputs)
        self.aux = None
        if aux_heads:
            self.aux = nn.ModuleDict({
                name: nn.Linear(self.fused_dim, AUX_TARGETS[name] * (self.n_slots if name in PER_SLOT_TARGETS else 1))
                for name in aux_heads
            })

    @property
    def model_kwargs(self) -> dict[str, Any]:
        return {
            "modality": self.modality,
            "task": self.task,
            "n_slots": self.n_slots,
            "n_classes": self.n_classes,
            "n_attributes": self.n_attributes,
            "visual_in_channels": self.visual_in_channels,
            "frame_pooling": self.frame_pooling,
            "audio_input_scale": self.audio_input_scale,
            "audio_temporal_pooling": self.audio_temporal_pooling,
            "audio_short_clip": self.audio_short_clip,
            # added later: stored only when not the default, so that checkpoints without them read as before
            **({"audio_model": self.audio_model} if self.audio_model != "soundnet8" else {}),
            **({"aux_heads": list(self.aux_heads)} if self.aux_heads else {}),
        }

    def embed(self, audio: torch.Tensor | None = None, image: torch.Tensor | None = None) -> torch.Tensor:
        """The fused latent vector ``(batch, fused_dim)``: audio (1,024) then visual (512) features.

        Inputs the modality does not use are ignored, so a loader may always pass both.
        """
        parts = []
        if self.audio_stream is not None:
            if audio is None:
                raise ValueError(f"modality={self.modality!r} needs 'audio' of shape (batch, samples); got None")
            parts.append(self.audio_stream(audio))
        if self.visual_stream is not None:
            if image is None:
                raise ValueError(f"modality={self.modality!r} needs 'image' of shape (batch, C, H, W); got None")
            parts.append(self.visual_stream(image))
        if len(parts) == 2 and parts[0].shape[0] != parts[1].shape[0]:
            raise ValueError(
                f"'audio' and 'image' batch sizes differ: {parts[0].shape[0]} clips vs {parts[1].shape[0]} images"
            )
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)

    def forward(self, audio: torch.Tensor | None = None, image: torch.Tensor | None = None, *,
                with_aux: bool = False, with_embedding: bool = False):
        """Per-slot logits ``(batch, n_slots, n_outputs)``; with ``with_aux`` also the auxiliary heads'
        outputs by name: ``(batch, 1)`` per clip, ``(batch, n_slots, width)`` per slot, as ``(logits, aux)``.
        With ``with_embedding``, ``(logits, aux, embedding)``: the fused latent vector of :meth:`embed` too
        (``aux`` empty unless ``with_aux``), through ``forward`` so that a distributed wrapper sees it."""
        fused = self.embed(audio=audio, image=image)
        logits = self.head(fused).reshape(fused.shape[0], self.n_slots, self.n_outputs)
        if not (with_aux or with_embedding):
            return logits
        aux = {}
        for name, layer in (self.aux.items() if self.aux is not None and with_aux else ()):
            out = layer(fused)
            aux[name] = out.reshape(fused.shape[0], self.n_slots, -1) if name in PER_SLOT_TARGETS else out
        return (logits, aux, fused) if with_embedding else (logits, aux)

    def loss(self, logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
        """The task's masked loss (cross-entropy for material, BCE for attributes)."""
        if self.task == "material":
            return masked_material_loss(logits, targets, slot_mask)
        return masked_attribute_loss(logits, targets, slot_mask)


@register_model("two_stream_net")
def two_stream_net(
    *,
    weights: str | os.PathLike | None = None,
    progress: bool = False,
    **kwargs: Any,
) -> TwoStreamNet:
    """The paper's two-stream network (random init, or from a local checkpoint file).

    ``weights`` is None or a path to a :func:`~av_models.checkpoint.save_checkpoint`
    file (or bare state dict), read with ``torch.load(..., weights_only=True)``;
    stored constructor arguments fill in those not given and contradicting ones
    raise ValueError. ``progress`` is accepted for torchvision compatibility.
    ``kwargs`` go to :class:`TwoStreamNet`.
    """
    del progress
    if weights is None:
        return TwoStreamNet(**kwargs)
    if not isinstance(weights, (str, os.PathLike)):
        raise TypeError(f"'weights' must be None or a path to a checkpoint file; got {type(weights).__name__}")
    return build_with_weights(
        TwoStreamNet,
        model_name=TwoStreamNet.model_name,
        weights_path=weights,
        kwargs=kwargs,
        free_kwargs=TwoStreamNet.free_kwargs,
    )
