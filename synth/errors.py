"""Exception and warning types shared by the generator stages."""

from __future__ import annotations

__all__ = [
    "AudibleShapesError",
    "ConfigError",
    "MeshError",
    "ModalError",
    "AudioError",
    "RenderError",
    "ModeBudgetWarning",
    "NoAudibleModesWarning",
]


class AudibleShapesError(Exception):
    """Base of the project's own errors: a problem with what the user asked for, not a bug.

    The command line prints these as one line (``audible-shapes CMD: error: MESSAGE``) and exits
    with status 2. Each subclass also derives from the built-in it always was (``ValueError``,
    ``RuntimeError``), so code that catches those keeps working.
    """


class ConfigError(AudibleShapesError, ValueError):
    """A configuration value or key is invalid; the message names it."""


class MeshError(AudibleShapesError, ValueError):
    """A surface or volume mesh cannot be used; the message says what is wrong."""


class ModalError(AudibleShapesError, RuntimeError):
    """The modal eigensolve failed or returned something unusable."""


class AudioError(AudibleShapesError, ValueError):
    """An impact, pickup or synthesis parameter is invalid."""


class RenderError(AudibleShapesError, ValueError):
    """A rendering or video-writing argument is invalid; the message names it."""


class ModeBudgetWarning(UserWarning):
    """The mode budget stopped the eigensolve before the requested band was covered."""


class NoAudibleModesWarning(UserWarning):
    """No vibration mode falls inside the requested frequency band."""
