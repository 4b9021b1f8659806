"""Checkpoints: atomic writes, ``weights_only`` reads, and clear errors.

A checkpoint written by :func:`save_checkpoint` is one ``torch.save`` file holding
a plain mapping (nothing but tensors, strings, numbers, lists and dicts, so it
loads with ``torch.load(..., weights_only=True)``)::

    {"format": "audible-shapes.checkpoint", "format_version": 1,
     "model_name": "soundnet8", "model_kwargs": {...},
     "state_dict": {...}, "config": {...}, "torch_version": "2.x"}

``model_name`` / ``model_kwargs`` let a builder rebuild the architecture the
weights belong to (``soundnet8(weights="run/best.pt")``); ``config`` is the
caller's own record (training options, epoch, metrics) and is returned as given.
A bare state-dict file (what ``torch.save(model.state_dict(), path)`` writes) is
read as well, with an empty config.

Every failure -- missing file, unreadable or corrupt file, unexpected content, or a
state dict that does not fit the model -- raises :class:`CheckpointError`, a
``ValueError`` whose message names the file and what is wrong.
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

import torch
from torch import nn

__all__ = [
    "CheckpointError",
    "Checkpoint",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_FORMAT_VERSION",
    "save_checkpoint",
    "read_checkpoint",
    "load_checkpoint",
    "check_state_dict_matches",
    "atomic_write_bytes",
]

CHECKPOINT_FORMAT = "audible-shapes.checkpoint"
CHECKPOINT_FORMAT_VERSION = 1

#: How many key names a mismatch message lists before "... and N more".
_MAX_LISTED_KEYS = 8

ModelT = TypeVar("ModelT", bound=nn.Module)


class CheckpointError(ValueError):
    """A checkpoint or weights file is missing, unreadable, corrupt or does not fit the model."""


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a new file in the same folder and a rename, so a reader (or a crash)
    never sees half a file. (av_models' own: it does not import the generator, see tests/test_layering.py.)"""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    try:
        # O_EXCL: a fresh file whose permissions follow the umask, as a plain open() would give
        with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint file holds.

    Attributes
    ----------
    path : Path
        The file it was read from.
    state_dict : dict of str to Tensor
        Parameters and buffers, on the CPU.
    config : dict
        The caller's record saved with it (empty for a bare state-dict file).
    model_name : str or None
        Registry name of the model that wrote it (None for a bare state-dict file).
    model_kwargs : dict
        Constructor arguments of that model (empty for a bare state-dict file).
    """

    path: Path
    state_dict: dict[str, torch.Tensor]
    config: dict[str, Any] = field(default_factory=dict)
    model_name: str | None = None
    model_kwargs: dict[str, Any] = field(default_factory=dict)


def _check_plain(value: Any, where: str) -> None:
    """Raise ValueError naming ``where`` if ``value`` would not load under ``weights_only=True``."""
    if value is None or isinstance(value, (bool, int, str, torch.Tensor)):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            # NaN would also make later equality checks of saved kwargs fail.
            raise ValueError(f"'{where}' must be a finite number; got {value!r}")
        return
    if isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_plain(item, f"{where}[{index}]")
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                raise ValueError(f"'{where}' keys must be strings; got {key!r}")
            _check_plain(item, f"{where}.{key}")
        return
    raise ValueError(
        f"'{where}' must hold only None, bool, int, float, str, tensors, lists and dicts "
        f"(what torch.load(weights_only=True) reads); got {type(value).__name__} {value!r}"
    )


def save_checkpoint(path: str | os.PathLike, model: nn.Module, config: Mapping[str, Any]) -> Path:
    """Write ``model``'s state dict and ``config`` to ``path`` atomically.

    The file is written to a temporary name in the same folder and renamed with
    ``os.replace``, so a crash never leaves a half-written checkpoint at ``path``.

    Parameters
    ----------
    path : str or path-like
        Destination file; its folder is created if needed.
    model : nn.Module
        The model; if it has ``model_name`` and ``model_kwargs`` (all models of this
        package do), they are stored so a builder can rebuild it.
    config : mapping of str
        Plain values only (None, bool, int, float, str, tensors, lists, dicts).

    Returns
    -------
    Path
        ``path``.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"'model' must be a torch.nn.Module; got {type(model).__name__}")
    if not isinstance(config, Mapping):
        raise ValueError(f"'config' must be a mapping of str; got {type(config).__name__}")
    _check_plain(dict(config), "config")
    model_kwargs = dict(getattr(model, "model_kwargs", {}) or {})
    _check_plain(model_kwargs, "model_kwargs")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "model_name": getattr(model, "model_name", None),
        "model_kwargs": model_kwargs,
        "state_dict": {name: tensor.detach().cpu() for name, tensor in model.state_dict().items()},
        "config": dict(config),
        "torch_version": str(torch.__version__),  # TorchVersion itself is not weights_only-loadable
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return atomic_write_bytes(Path(path), buffer.getvalue())


def _is_state_dict(obj: Any) -> bool:
    return isinstance(obj, Mapping) and all(
        isinstance(key, str) and isinstance(value, torch.Tensor) for key, value in obj.items()
    )


def _reason(exc: BaseException) -> str:
    """The informative line of a ``torch.load`` error (weights_only errors put it after boilerplate)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    for line in lines:
        if "Unsupported global" in line or "WeightsUnpickler error" in line:
            return line
    return lines[0] if lines else ""


def read_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint or bare state-dict file with ``torch.load(..., weights_only=True)``.

    Raises
    ------
    CheckpointError
        If the file is missing, cannot be unpickled (corrupt, truncated, not a
        PyTorch file, or holding objects ``weights_only`` refuses), or holds
        something other than a checkpoint of this package or a state dict.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint file not found: {path}")
    if not path.is_file():
        raise CheckpointError(f"checkpoint path is not a file: {path}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad files
        raise CheckpointError(
            f"{path}: not a readable PyTorch checkpoint (corrupt, truncated, or not loadable with "
            f"weights_only=True): {type(exc).__name__}: {_reason(exc)}"
        ) from exc

    if isinstance(obj, Mapping) and obj.get("format") == CHECKPOINT_FORMAT:
        version = obj.get("format_version")
        if version != CHECKPOINT_FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: checkpoint format_version {version!r} is not supported "
                f"(this version reads {CHECKPOINT_FORMAT_VERSION})"
            )
        state_dict = obj.get("state_dict")
        if not _is_state_dict(state_dict):
            raise CheckpointError(f"{path}: 'state_dict' entry is not a mapping of str to tensors")
        config = obj.get("config", {})
        model_kwargs = obj.get("model_kwargs", {})
        model_name = obj.get("model_name")
        if not isinstance(config, Mapping) or not isinstance(model_kwargs, Mapping):
            raise CheckpointError(f"{path}: 'config' and 'model_kwargs' entries must be mappings")
        if model_name is not None and not isinstance(model_name, str):
            raise CheckpointError(f"{path}: 'model_name' must be a string; got {model_name!r}")
        return Checkpoint(path, dict(state_dict), dict(config), model_name, dict(model_kwargs))
    if _is_state_dict(obj):
        return Checkpoint(path, dict(obj))
    raise CheckpointError(
        f"{path}: holds a {type(obj).__name__}, neither an audible-shapes checkpoint "
        f"nor a state dict (a mapping of str to tensors)"
    )


def _listed(names: list[str]) -> str:
    shown = ", ".join(names[:_MAX_LISTED_KEYS])
    if len(names) > _MAX_LISTED_KEYS:
        shown += f", ... and {len(names) - _MAX_LISTED_KEYS} more"
    return shown


def check_state_dict_matches(model: nn.Module, state_dict: Mapping[str, torch.Tensor], *, source: str) -> None:
    """Raise :class:`CheckpointError` unless ``state_dict`` has exactly ``model``'s keys and shapes.

    The message lists missing keys, unexpected keys and shape mismatches, naming
    ``source`` (usually the file path).
    """
    expected = model.state_dict()
    missing = [name for name in expected if name not in state_dict]
    unexpected = [name for name in state_dict if name not in expected]
    mismatched = [
        f"{name}: file {tuple(state_dict[name].shape)} vs model {tuple(expected[name].shape)}"
        for name in expected
        if name in state_dict and tuple(state_dict[name].shape) != tuple(expected[name].shape)
    ]
    if not (missing or unexpected or mismatched):
        return
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s): {_listed(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key(s): {_listed(unexpected)}")
    if mismatched:
        problems.append(f"{len(mismatched)} shape mismatch(es): {_listed(mismatched)}")
    message = f"{source} does not match {type(model).__name__}: " + "; ".join(problems)
    if unexpected and all(name.startswith("module.") for name in unexpected):
        message += " (keys start with 'module.': strip the DataParallel/DDP prefix before saving)"
    raise CheckpointError(message)


def load_checkpoint(
    path: str | os.PathLike, *, expected_model: nn.Module | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read ``path`` and return ``(state_dict, config)``.

    Parameters
    ----------
    path : str or path-like
        A file written by :func:`save_checkpoint`, or a bare state-dict file.
    expected_model : nn.Module, optional
        If given, the state dict must have exactly its keys and shapes (checked,
        not loaded: call ``expected_model.load_state_dict(state_dict)`` after).

    Raises
    ------
    CheckpointError
        Missing or corrupt file, unexpected content, or a state dict that does not
        fit ``expected_model`` (the message lists missing / unexpected keys and
        mismatched shapes).
    """
    checkpoint = read_checkpoint(path)
    if expected_model is not None:
        check_state_dict_matches(expected_model, checkpoint.state_dict, source=str(checkpoint.path))
    return checkpoint.state_dict, checkpoint.config


def _normalized(value: Any) -> Any:
    """Lists and tuples compare equal after a round trip through a file."""
    if isinstance(value, (list, tuple)):
        return tuple(_normalized(item) for item in value)
    return value


def build_with_weights(
    model_cls: Callable[..., ModelT],
    *,
    model_name: str,
    weights_path: str | os.PathLike,
    kwargs: dict[str, Any],
    free_kwargs: frozenset[str] = frozenset(),
    adapt_state_dict: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]] | None = None,
) -> ModelT:
    """Build ``model_cls`` from a weights file, as torchvision's builders do with a weights enum.

    Constructor arguments stored in the file fill in those not given; an explicit
    argument contradicting a stored one raises ValueError (as torchvision does
    for ``num_classes``), except those in ``free_kwargs``, which do not affect
    what the weights mean. ``adapt_state_dict`` may rename keys of foreign formats
    before the strict key and shape check.
    """
    checkpoint = read_checkpoint(weights_path)
    if checkpoint.model_name is not None and checkpoint.model_name != model_name:
        raise CheckpointError(
            f"{checkpoint.path} holds weights of model {checkpoint.model_name!r}, not {model_name!r}"
        )
    kwargs = dict(kwargs)
    for name, stored in checkpoint.model_kwargs.items():
        if name in kwargs and name not in free_kwargs and _normalized(kwargs[name]) != _normalized(stored):
            raise ValueError(
                f"The parameter '{name}' expected value {stored!r} (stored in {checkpoint.path}) "
                f"but got {kwargs[name]!r} instead."
            )
        kwargs.setdefault(name, stored)
    model = model_cls(**kwargs)
    state_dict = checkpoint.state_dict
    if adapt_state_dict is not None:
        state_dict = adapt_state_dict(state_dict)
    check_state_dict_matches(model, state_dict, source=str(checkpoint.path))
    model.load_state_dict(state_dict)
    return model
