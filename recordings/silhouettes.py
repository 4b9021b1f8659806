"""Object silhouettes from real video by background subtraction (OpenCV), as the paper's Sec. 7.2 does.

The paper evaluates its silhouette-trained models on Physics 101 videos whose silhouettes "come from background
subtraction".  :func:`extract_silhouettes` runs one of OpenCV's subtractors (``cv2.createBackgroundSubtractorMOG2``
or ``...KNN``) over a clip's frames in order and returns binary masks in the format the renderer's
``'silhouette'`` appearance writes (0 / 255, equal in R, G and B), so that a model trained on rendered silhouettes
sees the same kind of input.

The background model is learned either from a clean plate (``background``: frames of the empty scene, as a
fixed camera records before the object enters) or, without one, from the clip's own frames: the subtractor
then only separates what moves, and an object that rests long enough fades into the background.  Shadows
are foreground by default: the subtractors' shadow test (a pixel darker than the background by a factor
between 0.5 and 1 with the same chromaticity) also takes dark grey objects, such as a steel ball on a light
floor, for shadows (``detect_shadows=True`` treats what it marks as background).  A morphological opening removes isolated pixels and
a closing fills small holes; :func:`largest_component` optionally keeps the largest blob.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["SILHOUETTE_METHODS", "SilhouetteOptions", "extract_silhouettes", "largest_component"]

SILHOUETTE_METHODS = ("mog2", "knn")
_SHADOW = 127
_PRIMING_FRAMES = 20


@dataclasses.dataclass(frozen=True)
class SilhouetteOptions:
    """How :func:`extract_silhouettes` separates objects from the background.

    ``method``: ``mog2`` (default, Zivkovic 2004) or ``knn`` (Zivkovic and van der Heijden 2006).
    ``history``: frames the background model remembers.  ``threshold``: MOG2's ``varThreshold`` (squared
    Mahalanobis distance) or KNN's ``dist2Threshold``; None takes OpenCV's default (16 and 400).
    ``kernel_px``: the side of the square opening / closing element at the working resolution (0: none).
    ``keep_largest``: keep only the largest connected blob of each mask.  ``detect_shadows``: count what the
    subtractor marks as shadow as background (default: foreground, see the module docstring).
    """

    method: str = "mog2"
    history: int = 200
    threshold: float | None = None
    kernel_px: int = 3
    keep_largest: bool = True
    detect_shadows: bool = False

    def __post_init__(self) -> None:
        if self.method not in SILHOUETTE_METHODS:
            raise ValueError(f"silhouette method must be one of {SILHOUETTE_METHODS}; got {self.method!r}")
        if isinstance(self.history, bool) or not isinstance(self.history, int) or self.history < 1:
            raise ValueError(f"silhouette 'history' must be an integer >= 1; got {self.history!r}")
        if self.threshold is not None and not float(self.threshold) > 0:
            raise ValueError(f"silhouette 'threshold' must be > 0; got {self.threshold!r}")
        if isinstance(self.kernel_px, bool) or not isinstance(self.kernel_px, int) or self.kernel_px < 0:
            raise ValueError(f"silhouette 'kernel_px' must be an integer >= 0; got {self.kernel_px!r}")


def _subtractor(options: SilhouetteOptions):
    import cv2

    if options.method == "mog2":
        kwargs = {} if options.threshold is None else {"varThreshold": float(options.threshold)}
        return cv2.createBackgroundSubtractorMOG2(history=options.history, detectShadows=options.detect_shadows,
                                                  **kwargs)
    kwargs = {} if options.threshold is None else {"dist2Threshold": float(options.threshold)}
    return cv2.createBackgroundSubtractorKNN(history=options.history, detectShadows=options.detect_shadows,
                                                  **kwargs)


def _check_frames(name: str, frames) -> np.ndarray:
    array = np.asarray(frames)
    if array.dtype != np.uint8 or array.ndim != 4 or array.shape[-1] != 3 or array.shape[0] < 1:
        raise ValueError(f"'{name}' must be uint8 RGB frames of shape (n >= 1, H, W, 3); got {array.dtype} {array.shape}")
    return array


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected blob of a boolean mask (all False stays all False)."""
    import cv2

    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 1:
        return np.zeros_like(mask, dtype=bool)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest


def extract_silhouettes(frames: np.ndarray, *, background: np.ndarray | None = None,
                        options: SilhouetteOptions = SilhouetteOptions(),
                        output_size: tuple[int, int] | None = None) -> np.ndarray:
    """Binary object masks of video frames by background subtraction.

    Parameters
    ----------
    frames : (n_frames, H, W, 3) uint8
        The clip's frames, RGB, in time order.
    background : (n_background, H, W, 3) uint8, optional
        Frames of the empty scene (a clean plate).  The background model learns from them first (cycling
        through them for at least 20 frames) and is then frozen (learning rate 0) for the clip.  Without it the model learns from the clip as it goes.
    options : SilhouetteOptions
    output_size : (width, height), optional
        Scale the masks to this size (area averaging, then a threshold at one half), e.g. a model's input.

    Returns
    -------
    (n_frames, height, width, 3) uint8
        255 where an object is, 0 elsewhere, equal in the three channels.

    Raises
    ------
    ValueError
        Frames or a background of the wrong type or shape, or a background of another frame size.
    """
    import cv2

    clip = _check_frames("frames", frames)
    learn_rate = -1.0  # OpenCV's automatic rate
    subtractor = _subtractor(options)
    if background is not None:
        plate = _check_frames("background", background)
        if plate.shape[1:] != clip.shape[1:]:
            raise ValueError(f"the background frames are {plate.shape[2]}x{plate.shape[1]} and the clip's "
                             f"{clip.shape[2]}x{clip.shape[1]}: they must be the same size")
        # a short plate (often one image) is shown repeatedly: KNN needs several samples per pixel
        for k in range(max(len(plate), _PRIMING_FRAMES)):
            subtractor.apply(cv2.cvtColor(plate[k % len(plate)], cv2.COLOR_RGB2BGR), learningRate=-1.0)
        learn_rate = 0.0
    kernel = (cv2.getStructuringElement(cv2.MORPH_RECT, (options.kernel_px, options.kernel_px))
              if options.kernel_px > 0 else None)
    width, height = (clip.shape[2], clip.shape[1]) if output_size is None else (int(output_size[0]), int(output_size[1]))
    out = np.zeros((clip.shape[0], height, width, 3), dtype=np.uint8)
    for k, frame in enumerate(clip):
        raw = subtractor.apply(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), learningRate=learn_rate)
        mask = (raw > _SHADOW).astype(np.uint8)
        if kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel)
        mask = mask.astype(bool)
        if options.keep_largest:
            mask = largest_component(mask)
        if (width, height) != (clip.shape[2], clip.shape[1]):
            scaled = cv2.resize(mask.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
            mask = scaled >= 0.5
        out[k] = np.where(mask[:, :, None], 255, 0).astype(np.uint8)
    return out
