"""Exception and warning types shared by the generator stages."""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "MeshError",
    "ModalError",
    "AudioError",
    "RenderError",
    "ModeBudgetWarning",
    "NoAudibleModesWarning",
]


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names it."""


class MeshError(ValueError):
    """A surface or volume mesh cannot be used; the message says what is wrong."""


class ModalError(RuntimeError):
    """The modal eigensolve failed or returned something unusable."""


class AudioError(ValueError):
    """An impact, pickup or synthesis parameter is invalid."""


class RenderError(ValueError):
    """A rendering or video-writing argument is invalid; the message names it."""


class ModeBudgetWarning(UserWarning):
    """The mode budget stopped the eigensolve before the requested band was covered."""


class NoAudibleModesWarning(UserWarning):
    """No vibration mode falls inside the requested frequency band."""
