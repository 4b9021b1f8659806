"""Video of a simulated scene: rasterized frames from rigid-body trajectories, mp4 with audio.

The paper's graphics engine (Sec. 3) rigidly moves each object by the centre position
and rotation that the physics engine produced and renders the scene at 30 frames per
second with Blender Cycles.  This module does the same with a rasterizer (pyrender on
Mesa, no GPU needed): frame ``k`` shows the scene at ``t = k / fps``.

Appearances
-----------
``'textured'``
    Each object in its material's colour, roughness and metalness (PBR
    metallic-roughness, :data:`MATERIAL_APPEARANCE`), with a procedural image texture
    (wood grain, stone speckle, marble veins, brushed metal, ...) generated here from
    a fixed seed per material (no files are read or downloaded).
``'textureless'``
    One uniform grey for every object, whatever its material: the paper uses
    texture-less videos for material recognition (Sec. 6.1) so that appearance carries
    no material label.  Two renders of one scene that differ only in materials are
    pixel-identical.
``'silhouette'``
    Binary object masks: 255 where an object is visible, 0 elsewhere (background and
    scenery), identical in R, G and B.  Drawn unlit and without multisampling
    (pyrender's ``RenderFlags.SEG``) and thresholded.  Scenery is drawn black but still
    writes depth, so a table leg in front of an object hides that part of its mask,
    as the background subtraction of the paper's Sec. 6.2 would.

Scenery (``static_meshes``) is drawn in :data:`SCENERY_COLOR_SRGB` in the first two modes;
lighting is one directional light from above and behind the camera plus ambient light (no
shadows, no environment reflections: metals show their colour through the ambient term and
a specular highlight).  Shading is pyrender's metallic-roughness model with a fragment shader of
this module in place of pyrender's general ``mesh.frag`` (served through pyrender's shader program
cache; it was most of a frame's time on llvmpipe): the same formula for one directional light, with
a polynomial fit of the output gamma (at most one 8-bit level from pyrender's).  On EGL shaded frames
are anti-aliased (pyrender's 4x MSAA framebuffer); OSMesa has no framebuffer objects in pyrender, so
its shaded frames are aliased.  Silhouettes are not anti-aliased on either.

Each process keeps one pyrender ``OffscreenRenderer`` (OpenGL context, compiled shaders,
framebuffers) per frame size for all its renders, and each call draws its own ``Scene``, so equal
inputs give equal bytes whatever the process rendered before.  Threads take turns.  A process forked
from one that has rendered cannot render (OpenGL state does not survive ``fork()``; use 'spawn').

OpenGL platform
---------------
PyOpenGL binds to one windowing/offscreen platform the first time ``OpenGL`` is
imported in a process, from ``PYOPENGL_PLATFORM``; it cannot be changed afterwards.
Before pyrender is first imported, :func:`gl_platform` sets ``PYOPENGL_PLATFORM`` to
the ``platform=`` argument, else the ``AUDIBLE_SHAPES_GL`` environment variable, else
``'egl'`` (headless Mesa llvmpipe or a GPU).  If an EGL context cannot be created (probed
in a short subprocess, so a broken driver cannot take this process down), it falls back
to ``'osmesa'`` with a :class:`RenderPlatformWarning`.  A later request for another
platform in the same process warns and keeps the first one.  Importing this module never
imports pyrender or OpenGL; rendering does.

Camera
------
A pinhole looking from ``camera_position_m`` at ``camera_look_at_m`` with world ``+z`` up
(``+y`` is used as the up hint when looking straight up or down), vertical field of view
``fov_deg``, square pixels.  :func:`project_points` is the same projection: pixel ``(x, y)``
with x to the right and y down, and the centre of pixel ``[row i, column j]`` at
``(x, y) = (j, i)`` (so the mean of a mask's column/row indices compares directly).
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import functools
import hashlib
import importlib.util
import math
import os
import subprocess
import sys
import threading
import warnings
import zlib
from fractions import Fraction
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh

__all__ = [
    "RenderObject",
    "MaterialAppearance",
    "MATERIAL_APPEARANCE",
    "TEXTURELESS_COLOR_SRGB",
    "SCENERY_COLOR_SRGB",
    "APPEARANCES",
    "GL_PLATFORMS",
    "AAC_SAMPLE_RATES_HZ",
    "RenderError",
    "RenderPlatformWarning",
    "gl_platform",
    "camera_pose",
    "frame_times_s",
    "interpolate_poses",
    "project_points",
    "render_frames",
    "write_video",
]

APPEARANCES = ("textured", "textureless", "silhouette")
GL_PLATFORMS = ("egl", "osmesa")
GL_PLATFORM_ENV = "AUDIBLE_SHAPES_GL"


class RenderError(ValueError):
    """A rendering or video-writing argument is invalid; the message names it."""


class RenderPlatformWarning(UserWarning):
    """The OpenGL platform differs from the one requested (fallback, or already fixed)."""


# ---------------------------------------------------------------------------------------------
# Appearance table
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MaterialAppearance:
    """How a material looks in ``'textured'`` renders.

    Parameters
    ----------
    base_color_srgb : (3,) floats in [0, 1]
        Display (sRGB) colour; converted to linear for the PBR shader.
    roughness : float in [0, 1]
        glTF perceptual roughness.
    metallic : float in [0, 1]
        glTF metalness (1 for steel and aluminum).
    pattern : {'plain', 'grain', 'speckle', 'veins', 'brushed', 'mottled'}
        Procedural texture multiplied onto the base colour.
    """

    base_color_srgb: tuple[float, float, float]
    roughness: float
    metallic: float = 0.0
    pattern: str = "plain"


#: Appearance of each material (configs/materials.yaml names).  Base colours are those of
#: ``experiments/shapes_cmd.py`` (MATERIAL_COLORS) so figures and videos agree; roughness and
#: metalness are ordinary glTF values for the finish (glazed ceramic, polished marble, raw MDF).
#: Glass is drawn opaque (a rasterizer has no refraction): tinted and very smooth.
MATERIAL_APPEARANCE: dict[str, MaterialAppearance] = {
    "ceramic": MaterialAppearance((0.93, 0.91, 0.86), roughness=0.25, pattern="plain"),
    "polystyrene": MaterialAppearance((0.95, 0.55, 0.35), roughness=0.60, pattern="plain"),
    "steel": MaterialAppearance((0.62, 0.65, 0.70), roughness=0.35, metallic=1.0, pattern="brushed"),
    "mdf": MaterialAppearance((0.72, 0.58, 0.42), roughness=0.85, pattern="speckle"),
    "wood": MaterialAppearance((0.70, 0.50, 0.30), roughness=0.70, pattern="grain"),
    "polycarbonate": MaterialAppearance((0.45, 0.65, 0.90), roughness=0.30, pattern="plain"),
    "aluminum": MaterialAppearance((0.80, 0.82, 0.85), roughness=0.45, metallic=1.0, pattern="brushed"),
    "glass": MaterialAppearance((0.60, 0.85, 0.85), roughness=0.05, pattern="plain"),
    "granite": MaterialAppearance((0.55, 0.52, 0.50), roughness=0.60, pattern="speckle"),
    "slate": MaterialAppearance((0.38, 0.40, 0.44), roughness=0.75, pattern="mottled"),
    "oak": MaterialAppearance((0.62, 0.44, 0.26), roughness=0.65, pattern="grain"),
    "marble": MaterialAppearance((0.92, 0.92, 0.90), roughness=0.20, pattern="veins"),
}

#: Every object in ``'textureless'`` renders: mid grey, dielectric, semi-matte.
TEXTURELESS_COLOR_SRGB = (0.55, 0.55, 0.55)
TEXTURELESS_ROUGHNESS = 0.6
#: Scenery (floor, ramps, tables) in ``'textured'`` and ``'textureless'`` renders: a light warm grey,
#: lighter than the texture-less objects so that they stand out.
SCENERY_COLOR_SRGB = (0.78, 0.77, 0.74)
SCENERY_ROUGHNESS = 0.9
#: Background (no geometry) in shaded renders.
BACKGROUND_COLOR_SRGB = (0.87, 0.89, 0.92)
#: Light: a directional key light (pyrender intensity, glTF lux) and ambient light (linear RGB, multiplies the
#: base colour), tuned by eye so that faces turned from the light stay readable.
KEY_LIGHT_INTENSITY = 3.0
AMBIENT_LIGHT = 0.35
#: Texture tile size on objects (metres per texture repeat) and texture resolution (pixels).
TEXTURE_PERIOD_M = 0.15
TEXTURE_SIZE_PX = 256
#: Clipping: near plane (m); the far plane is at infinity.
Z_NEAR_M = 0.01

_PATTERNS = ("plain", "grain", "speckle", "veins", "brushed", "mottled")


def _srgb_to_linear(c) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclasses.dataclass(frozen=True, eq=False)
class RenderObject:
    """One dynamic object to draw.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Surface in the body frame (metres; origin at the centre of mass), the frame whose
        world pose the simulation reports.
    material : str
        A key of :data:`MATERIAL_APPEARANCE` (ceramic, polystyrene, steel, mdf, wood,
        polycarbonate, aluminum, glass, granite, slate, oak, marble).
    """

    mesh: trimesh.Trimesh
    material: str

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise RenderError(f"'mesh' of RenderObject must be a trimesh.Trimesh; got {type(self.mesh).__name__}")
        if len(self.mesh.faces) == 0:
            raise RenderError("'mesh' of RenderObject has no faces")
        if not np.all(np.isfinite(self.mesh.vertices)):
            raise RenderError("'mesh' of RenderObject has non-finite vertices")
        if self.material not in MATERIAL_APPEARANCE:
            raise RenderError(f"'material' of RenderObject must be one of {sorted(MATERIAL_APPEARANCE)}; "
                              f"got {self.material!r}")


# ---------------------------------------------------------------------------------------------
# OpenGL platform
# ---------------------------------------------------------------------------------------------

_platform_state: dict[str, str] = {}

# Creates the same EGL context pyrender's EGLPlatform does (device EGL_DEVICE_ID, 8-bit RGB,
# 24-bit depth, OpenGL 4.1 core, surfaceless) with ctypes only; exit status 0 if it worked.
_EGL_PROBE = r"""
import ctypes, os, sys
egl = ctypes.CDLL("libEGL.so.1")
vp, ci = ctypes.c_void_p, ctypes.c_int
egl.eglGetProcAddress.restype = vp
egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
def fn(name, res, *args):
    addr = egl.eglGetProcAddress(name)
    return ctypes.CFUNCTYPE(res, *args)(addr) if addr else None
egl.eglGetDisplay.restype = vp; egl.eglGetDisplay.argtypes = [vp]
for name in ("eglInitialize", "eglChooseConfig", "eglBindAPI", "eglMakeCurrent", "eglDestroyContext", "eglTerminate"):
    getattr(egl, name).restype = ci
egl.eglInitialize.argtypes = [vp, ctypes.POINTER(ci), ctypes.POINTER(ci)]
egl.eglChooseConfig.argtypes = [vp, ctypes.POINTER(ci), ctypes.POINTER(vp), ci, ctypes.POINTER(ci)]
egl.eglBindAPI.argtypes = [ctypes.c_uint]
egl.eglCreateContext.restype = vp; egl.eglCreateContext.argtypes = [vp, vp, vp, ctypes.POINTER(ci)]
egl.eglMakeCurrent.argtypes = [vp, vp, vp, vp]
query = fn(b"eglQueryDevicesEXT", ci, ci, ctypes.POINTER(vp), ctypes.POINTER(ci))
platform_display = fn(b"eglGetPlatformDisplayEXT", vp, ctypes.c_uint, vp, vp)
index = int(os.environ.get("EGL_DEVICE_ID", "0"))
if query is not None and platform_display is not None:
    n = ci()
    if not query(0, None, ctypes.byref(n)) or n.value <= index:
        sys.exit(2)
    devices = (vp * n.value)()
    query(n.value, devices, ctypes.byref(n))
    display = platform_display(0x313F, devices[index], None)
else:
    display = egl.eglGetDisplay(None)
if not display:
    sys.exit(3)
major, minor = ci(), ci()
if not egl.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
    sys.exit(4)
attrs = (ci * 15)(0x3033, 0x1, 0x3022, 8, 0x3024, 8, 0x3023, 8, 0x3025, 24, 0x303F, 0x308E, 0x3040, 0x8, 0x3038)
config, count = vp(), ci()
if not egl.eglChooseConfig(display, attrs, ctypes.byref(config), 1, ctypes.byref(count)) or count.value < 1:
    sys.exit(5)
if not egl.eglBindAPI(0x30A2):
    sys.exit(6)
ctx_attrs = (ci * 7)(0x3098, 4, 0x30FB, 1, 0x30FD, 0x1, 0x3038)
context = egl.eglCreateContext(display, config, None, ctx_attrs)
if not context:
    sys.exit(7)
ok = egl.eglMakeCurrent(display, None, None, context)
egl.eglMakeCurrent(display, None, None, None)
egl.eglDestroyContext(display, context)
egl.eglTerminate(display)
sys.exit(0 if ok else 8)
"""


_EGL_PROBE_FAILURES = {
    2: "no EGL device with index EGL_DEVICE_ID (default 0)",
    3: "eglGetPlatformDisplayEXT / eglGetDisplay returned no display",
    4: "eglInitialize failed",
    5: "no EGL config with 8-bit RGB, 24-bit depth, pbuffer and OpenGL support",
    6: "eglBindAPI(EGL_OPENGL_API) failed",
    7: "eglCreateContext failed for OpenGL 4.1 core",
    8: "eglMakeCurrent without a surface failed",
}


def _egl_context_works(timeout_s: float = 30.0) -> tuple[bool, str]:
    """Whether an EGL context like pyrender's can be created (tried in a subprocess)."""
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # pyrender hides DISPLAY too
    try:
        done = subprocess.run([sys.executable, "-I", "-S", "-c", _EGL_PROBE], env=env, capture_output=True,
                              timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, f"{type(exc).__name__}: {exc}"
    if done.returncode == 0:
        return True, ""
    if done.returncode in _EGL_PROBE_FAILURES:
        return False, _EGL_PROBE_FAILURES[done.returncode]
    tail = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or [""]
    return False, f"EGL probe exit status {done.returncode}: {tail[0]}".rstrip(": ")


def gl_platform(platform: str | None = None, *, _stacklevel: int = 2) -> str:
    """Choose the OpenGL platform for this process (once) and return it: ``'egl'`` or ``'osmesa'``.

    Parameters
    ----------
    platform : {'egl', 'osmesa'} or None
        Requested platform; ``None`` reads ``AUDIBLE_SHAPES_GL`` (default ``'egl'``).

    Notes
    -----
    The choice is fixed once OpenGL is imported in a process (PyOpenGL binds its function
    pointers at import; rendering imports it).  Until then each call sets ``PYOPENGL_PLATFORM``
    (overriding a value already in the environment); with ``'egl'`` it first checks, once, in a
    subprocess that an EGL context can be created and otherwise falls back to ``'osmesa'`` with
    a warning.  Afterwards, asking for another platform warns and returns the one in use
    (asking for 'egl' again after the fallback does not warn).  If OpenGL was imported before
    this function ran, the platform PyOpenGL took is kept when it is egl or osmesa; otherwise
    RenderError.
    """
    source = "platform"
    if platform is None:
        platform = os.environ.get(GL_PLATFORM_ENV) or "egl"
        source = GL_PLATFORM_ENV if os.environ.get(GL_PLATFORM_ENV) else "default"
    requested = str(platform).strip().lower()
    if requested not in GL_PLATFORMS:
        raise RenderError(f"{source!r} must be one of {GL_PLATFORMS}; got {platform!r}")

    active = _platform_state.get("active")
    if "OpenGL.platform" in sys.modules:  # PyOpenGL has bound its platform: nothing can change it now
        if active is None:
            current = os.environ.get("PYOPENGL_PLATFORM", "")
            if current not in GL_PLATFORMS:
                raise RenderError(
                    f"OpenGL was imported in this process before synth.render chose a platform "
                    f"(PYOPENGL_PLATFORM={current!r}); offscreen rendering needs 'egl' or 'osmesa'. Set "
                    f"{GL_PLATFORM_ENV} (or PYOPENGL_PLATFORM) before anything imports OpenGL or pyrender.")
            _platform_state["active"] = active = current
        if requested != active and requested != _platform_state.get("fallback_from"):
            warnings.warn(f"the OpenGL platform of this process is already {active!r} (fixed once OpenGL is "
                          f"imported); ignoring the request for {requested!r}", RenderPlatformWarning,
                          stacklevel=_stacklevel)
        return active
    if active is not None and requested in (active, _platform_state.get("fallback_from")):
        return active  # chosen before (and EGL probed once), OpenGL not imported yet

    chosen = requested
    _platform_state.pop("fallback_from", None)
    if requested == "egl":
        works, why = _egl_context_works()
        if not works:
            warnings.warn(f"cannot create an EGL context ({why}); falling back to OSMesa "
                          f"(set {GL_PLATFORM_ENV}=osmesa to skip the EGL check)", RenderPlatformWarning,
                          stacklevel=_stacklevel)
            chosen = "osmesa"
            _platform_state["fallback_from"] = "egl"
    os.environ["PYOPENGL_PLATFORM"] = chosen
    _platform_state["active"] = chosen
    return chosen


def _preload_triton() -> None:
    """Load triton's native libraries before Mesa's llvmpipe, when triton is installed.

    Trap: triton bundles its own LLVM; loading it into a process where llvmpipe (Mesa's
    software rasterizer, itself linked against libLLVM) has already created a context
    crashes with a segfault -- e.g. rendering a clip, then importing torchvision (which
    imports torch._dynamo, which imports triton).  The other order works, so triton is
    loaded first.  This imports no torch.
    """
    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401
    except Exception:  # a broken triton only matters to torch.compile; rendering does not need it
        pass


def _import_pyrender(platform: str | None):
    chosen = gl_platform(platform, _stacklevel=4)  # warnings point at the caller of render_frames
    _preload_triton()
    try:
        import pyrender
    except Exception as exc:  # a missing libOSMesa / libEGL shows up here
        raise RuntimeError(f"cannot import pyrender with PYOPENGL_PLATFORM={chosen!r}: {exc}; see "
                           f"shared/reference/install.md (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri "
                           f"libgbm1 libosmesa6)") from exc
    return pyrender, chosen


# ---------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------


def _vector3(name: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RenderError(f"{name!r} must be a 3-vector of floats; got {value!r}") from exc
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise RenderError(f"{name!r} must be a finite 3-vector (metres); got {value!r}")
    return v


def _positive(name: str, value, *, upper: float | None = None) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise RenderError(f"{name!r} must be a number; got {value!r}") from exc
    if not math.isfinite(x) or x <= 0 or (upper is not None and x >= upper):
        limit = f"in (0, {upper:g})" if upper is not None else "> 0"
        raise RenderError(f"{name!r} must be {limit}; got {value!r}")
    return x


def _resolution(value) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in value)
        ok = all(float(v) == int(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise RenderError(f"'resolution' must be (height_px, width_px); got {value!r}") from exc
    if not ok or height < 1 or width < 1 or height > 8192 or width > 8192:
        raise RenderError(f"'resolution' must be two integers in [1, 8192] (height_px, width_px); got {value!r}")
    return height, width


def _check_trajectories(times_s, positions_m, rotations, n_objects: int):
    times = np.asarray(times_s, dtype=np.float64)
    if times.ndim != 1 or times.size == 0:
        raise RenderError(f"'times_s' must have shape (n_steps,) with n_steps >= 1; got {times.shape}")
    if not np.all(np.isfinite(times)):
        raise RenderError("'times_s' contains NaN or Inf")
    if times.size > 1 and not np.all(np.diff(times) > 0):
        raise RenderError("'times_s' must be strictly increasing")
    n_steps = times.size
    pos = np.asarray(positions_m, dtype=np.float64)
    if pos.shape != (n_steps, n_objects, 3):
        raise RenderError(f"'positions_m' must have shape (n_steps, n_objects, 3) = {(n_steps, n_objects, 3)}; "
                          f"got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise RenderError("'positions_m' contains NaN or Inf")
    rot = np.asarray(rotations, dtype=np.float64)
    if rot.shape != (n_steps, n_objects, 3, 3):
        raise RenderError(f"'rotations' must have shape (n_steps, n_objects, 3, 3) = {(n_steps, n_objects, 3, 3)}; "
                          f"got {rot.shape}")
    if not np.all(np.isfinite(rot)):
        raise RenderError("'rotations' contains NaN or Inf")
    if rot.size:
        gram_error = np.abs(np.einsum("...ji,...jk->...ik", rot, rot) - np.eye(3)).max()
        if gram_error > 1e-3 or np.linalg.det(rot).min() <= 0:
            raise RenderError(f"'rotations' must be proper rotation matrices (R^T R = I, det R = +1); "
                              f"worst |R^T R - I| = {gram_error:.3g}")
    return times, pos, rot


# ---------------------------------------------------------------------------------------------
# Poses and camera
# ---------------------------------------------------------------------------------------------


def _matrices_to_quaternions(r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (x, y, z, w), w >= 0.

    Bar-Itzhack's method: the eigenvector of the largest eigenvalue of a symmetric 4x4
    matrix, which is also the nearest rotation for slightly non-orthogonal input.
    """
    m = r
    k = np.empty(r.shape[:-2] + (4, 4))
    k[..., 0, 0] = m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2]
    k[..., 1, 1] = m[..., 1, 1] - m[..., 0, 0] - m[..., 2, 2]
    k[..., 2, 2] = m[..., 2, 2] - m[..., 0, 0] - m[..., 1, 1]
    k[..., 3, 3] = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    k[..., 0, 1] = k[..., 1, 0] = m[..., 1, 0] + m[..., 0, 1]
    k[..., 0, 2] = k[..., 2, 0] = m[..., 2, 0] + m[..., 0, 2]
    k[..., 1, 2] = k[..., 2, 1] = m[..., 2, 1] + m[..., 1, 2]
    k[..., 0, 3] = k[..., 3, 0] = m[..., 2, 1] - m[..., 1, 2]
    k[..., 1, 3] = k[..., 3, 1] = m[..., 0, 2] - m[..., 2, 0]
    k[..., 2, 3] = k[..., 3, 2] = m[..., 1, 0] - m[..., 0, 1]
    _, vectors = np.linalg.eigh(k / 3.0)
    q = vectors[..., :, -1]
    return q * np.where(q[..., 3:] < 0, -1.0, 1.0)


def _quaternions_to_matrices(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w), normalized here -> (..., 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (..., 4) unit quaternions with weights ``a`` of shape (...,)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def frame_times_s(*, duration_s: float, fps: float = 30.0) -> np.ndarray:
    """Times of the video frames, ``k / fps`` for ``k = 0 .. n_frames - 1``, shape (n_frames,).

    ``n_frames = round(duration_s * fps)`` (halves round up); at least one frame is required.
    """
    duration_s = _positive("duration_s", duration_s)
    fps = _positive("fps", fps)
    n_frames = int(math.floor(duration_s * fps + 0.5))
    if n_frames < 1:
        raise RenderError(f"'duration_s' = {duration_s!r} at {fps!r} fps gives no frame (needs >= {0.5 / fps:.4g} s)")
    return np.arange(n_frames, dtype=np.float64) / fps


def interpolate_poses(*, times_s, positions_m, rotations, query_times_s) -> tuple[np.ndarray, np.ndarray]:
    """Poses at arbitrary times: positions interpolated linearly, rotations by slerp.

    Parameters
    ----------
    times_s : (n_steps,) float, strictly increasing
    positions_m : (n_steps, n_objects, 3) float
    rotations : (n_steps, n_objects, 3, 3) float, body-to-world
    query_times_s : (n_query,) float

    Returns
    -------
    positions_m : (n_query, n_objects, 3) float64
    rotations : (n_query, n_objects, 3, 3) float64

    Times before ``times_s[0]`` take the first pose and times after ``times_s[-1]`` the last
    (the simulation stopped: objects are held where they came to rest).
    """
    positions_m = np.asarray(positions_m, dtype=np.float64)
    n_objects = positions_m.shape[1] if positions_m.ndim == 3 else 0
    times, pos, rot = _check_trajectories(times_s, positions_m, rotations, n_objects)
    query = np.asarray(query_times_s, dtype=np.float64).reshape(-1)
    n_steps = times.size
    lower = np.clip(np.searchsorted(times, query, side="right") - 1, 0, n_steps - 1)
    upper = np.minimum(lower + 1, n_steps - 1)
    span = times[upper] - times[lower]
    alpha = np.where(span > 0, (query - times[lower]) / np.where(span > 0, span, 1.0), 0.0)
    alpha = np.clip(alpha, 0.0, 1.0)
    out_pos = pos[lower] + alpha[:, None, None] * (pos[upper] - pos[lower])
    if rot.shape[1] == 0:
        return out_pos, np.zeros((query.size, 0, 3, 3))
    quats = _matrices_to_quaternions(rot)  # (n_steps, n_objects, 4)
    weights = np.broadcast_to(alpha[:, None], (query.size, rot.shape[1]))
    out_rot = _quaternions_to_matrices(_slerp(quats[lower], quats[upper], weights))
    exact = alpha == 0.0  # keep recorded matrices bit for bit where no interpolation is needed
    out_rot[exact] = rot[lower[exact]]
    return out_pos, out_rot


def camera_pose(*, camera_position_m, camera_look_at_m) -> np.ndarray:
    """Camera-to-world matrix (4, 4) of a look-at camera with world +z up (OpenGL axes:
    camera x right, y up, looking along -z).  Looking straight up or down uses +y as up hint."""
    eye = _vector3("camera_position_m", camera_position_m)
    target = _vector3("camera_look_at_m", camera_look_at_m)
    forward = target - eye
    distance = float(np.linalg.norm(forward))
    if distance < 1e-9:
        raise RenderError(f"'camera_look_at_m' must differ from 'camera_position_m'; both are {eye.tolist()}")
    forward /= distance
    up_hint = np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(np.cross(forward, up_hint)) < 1e-6:
        up_hint = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up_hint)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, up, -forward, eye
    return pose


def project_points(points_world, *, camera_position_m, camera_look_at_m, fov_deg: float,
                   resolution=(224, 224)) -> np.ndarray:
    """Pixel coordinates of world points in the renderer's camera.

    Parameters
    ----------
    points_world : (n, 3) or (3,) float, metres
    camera_position_m, camera_look_at_m : (3,) float
    fov_deg : float in (0, 180)
        Vertical field of view.
    resolution : (height_px, width_px)

    Returns
    -------
    (n, 2) float64
        ``(x, y)``: x to the right, y down, the centre of pixel ``[i, j]`` at ``(j, i)``.
        Points at or behind the camera plane are NaN.  Intrinsics:
        ``f = (height / 2) / tan(fov / 2)``, ``x = width/2 - 1/2 + f X/Z``,
        ``y = height/2 - 1/2 - f Y/Z`` for camera coordinates (X right, Y up, Z depth).
    """
    height, width = _resolution(resolution)
    fov = _positive("fov_deg", fov_deg, upper=180.0)
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.shape == (3,):
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise RenderError(f"'points_world' must have shape (n, 3); got {pts.shape}")
    pose = camera_pose(camera_position_m=camera_position_m, camera_look_at_m=camera_look_at_m)
    rel = pts - pose[:3, 3]
    x_cam = rel @ pose[:3, 0]
    y_cam = rel @ pose[:3, 1]
    depth = -(rel @ pose[:3, 2])
    focal_px = 0.5 * height / math.tan(math.radians(fov) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = 0.5 * width - 0.5 + focal_px * x_cam / depth
        y = 0.5 * height - 0.5 - focal_px * y_cam / depth
    out = np.stack([x, y], axis=-1)
    out[depth <= 0] = np.nan
    return out


# ---------------------------------------------------------------------------------------------
# Procedural textures
# ---------------------------------------------------------------------------------------------


def _periodic_noise(rng: np.random.Generator, size: int, scale_px: float, aspect: float = 1.0) -> np.ndarray:
    """Tileable smooth noise (size, size) in about [-1, 1]: white noise low-passed in Fourier space;
    ``aspect`` > 1 stretches features along image x."""
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    gain = np.exp(-0.5 * (scale_px * 2 * np.pi) ** 2 * ((fx * aspect) ** 2 + fy ** 2))
    field = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(size, size))
    return field / (3.0 * field.std() + 1e-12)


@functools.lru_cache(maxsize=None)
def _texture_image(material: str) -> np.ndarray:
    """(TEXTURE_SIZE_PX, TEXTURE_SIZE_PX, 3) uint8 sRGB texture of a material: its base colour times a
    tileable pattern; deterministic (seeded by the material name).  Cached, read-only."""
    look = MATERIAL_APPEARANCE[material]
    n = TEXTURE_SIZE_PX
    rng = np.random.default_rng(zlib.crc32(material.encode()))
    u = np.arange(n)[None, :] / n
    if look.pattern == "grain":  # growth rings: stripes along y, warped by low-frequency noise
        warp = _periodic_noise(rng, n, 24.0)
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (6 * u + 1.2 * warp))
        shade = 0.80 + 0.25 * rings ** 3 + 0.05 * _periodic_noise(rng, n, 1.5, aspect=0.1)
    elif look.pattern == "speckle":  # granite / MDF: fine grains of lighter and darker mineral
        shade = 1.0 + 0.18 * _periodic_noise(rng, n, 1.0) + 0.06 * _periodic_noise(rng, n, 8.0)
    elif look.pattern == "veins":  # marble: thin dark veins along a turbulent sine
        turbulence = _periodic_noise(rng, n, 20.0) + 0.5 * _periodic_noise(rng, n, 6.0)
        vein = np.abs(np.sin(2 * np.pi * (2 * u + 1.5 * turbulence)))
        shade = 0.72 + 0.28 * vein ** 0.25
    elif look.pattern == "brushed":  # metal: streaks along x
        shade = 1.0 + 0.08 * _periodic_noise(rng, n, 2.0, aspect=0.05)
    elif look.pattern == "mottled":  # slate: broad cloudy patches
        shade = 1.0 + 0.12 * _periodic_noise(rng, n, 20.0) + 0.05 * _periodic_noise(rng, n, 2.0)
    else:  # plain: a barely visible variation, so the surface is not perfectly uniform
        shade = 1.0 + 0.03 * _periodic_noise(rng, n, 12.0)
    shade = np.broadcast_to(shade, (n, n))
    image = np.asarray(look.base_color_srgb)[None, None, :] * shade[:, :, None]
    image = np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8)
    image.setflags(write=False)
    return image


def _surface_arrays(mesh: trimesh.Trimesh, *, with_uv: bool):
    """Positions (m, 3), normals (m, 3), triangle indices (k, 3) and, if asked, box-projected UVs (m, 2).

    Vertices are split along creases sharper than 30 degrees (trimesh ``smooth_shaded``), so boxes look
    flat and curved shapes smooth.  For UVs every triangle gets its own three vertices, projected onto the
    body-frame coordinate plane most facing it, one texture repeat per TEXTURE_PERIOD_M."""
    shaded = mesh.smooth_shaded
    vertices = np.asarray(shaded.vertices, dtype=np.float64)
    normals = np.asarray(shaded.vertex_normals, dtype=np.float64)
    faces = np.asarray(shaded.faces, dtype=np.int64)
    if not with_uv:
        return vertices, normals, faces, None
    corner_positions = vertices[faces].reshape(-1, 3)
    corner_normals = normals[faces].reshape(-1, 3)
    axis = np.argmax(np.abs(np.asarray(shaded.face_normals)), axis=1)
    planes = np.array([[1, 2], [0, 2], [0, 1]])[np.repeat(axis, 3)]
    uv = np.take_along_axis(corner_positions, planes, axis=1) / TEXTURE_PERIOD_M
    return corner_positions, corner_normals, np.arange(len(corner_positions)).reshape(-1, 3), uv


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------

# pyrender's mesh.frag (metallic-roughness BRDF: Schlick Fresnel, Smith-Schlick G, GGX D) for the
# scenes of this module only: one directional light, ambient light, constant material factors, an
# optional base colour texture, no shadows.  Its general version (loops over three light arrays,
# shadow and normal-map paths) was most of a frame's time on llvmpipe.  Uniform and input names are
# pyrender's, so pyrender's Renderer sets them.  The output gamma 2.2 is a fit in x^(1/2), x^(1/4)
# instead of pow() (costly on llvmpipe): within 0.006 of an 8-bit level of x^(1/2.2) for x >= 0.005,
# within 0.2 of a level below.
_FRAGMENT_SHADER = """#version 330 core
struct DirectionalLight {
    vec3 color;
    float intensity;
    vec3 direction;
};
struct Material {
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};
uniform Material material;
uniform DirectionalLight directional_lights[1];
uniform vec3 cam_pos;
uniform vec3 ambient_light;
in vec3 frag_position;
in vec3 frag_normal;
#ifdef HAS_BASE_COLOR_TEX
in vec2 uv_0;
#endif
out vec4 frag_color;
const float PI = 3.141592653589793;
const float min_roughness = 0.04;
void main()
{
    float roughness = clamp(material.roughness_factor, min_roughness, 1.0);
    float metallic = clamp(material.metallic_factor, 0.0, 1.0);
    vec4 base_color = material.base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    vec3 srgb = texture(material.base_color_texture, uv_0).rgb;
    base_color.rgb *= mix(srgb / vec3(12.92), pow((srgb + vec3(0.055)) / vec3(1.055), vec3(2.4)),
                          step(vec3(0.04045), srgb));
#endif
    vec3 c_diff = base_color.rgb * (1.0 - min_roughness) * (1.0 - metallic);
    vec3 f0 = mix(vec3(min_roughness), base_color.rgb, metallic);
    vec3 n = normalize(frag_normal);
    vec3 v = normalize(cam_pos - frag_position);
    vec3 l = normalize(-directional_lights[0].direction);
    vec3 radiance = directional_lights[0].intensity * directional_lights[0].color;
    vec3 h = normalize(l + v);
    float nl = clamp(dot(n, l), 0.001, 1.0);
    float nv = clamp(abs(dot(n, v)), 0.001, 1.0);
    float nh = clamp(dot(n, h), 0.0, 1.0);
    float vh = clamp(dot(v, h), 0.0, 1.0);
    vec3 F = f0 + (1.0 - f0) * pow(clamp(1.0 - vh, 0.0, 1.0), 5.0);
    float r = roughness + 1.0;
    float k = r * r / 8.0;
    float G = nv / (nv * (1.0 - k) + k) * (nl / (nl * (1.0 - k) + k));
    float a = roughness * roughness;
    float a2 = a * a;
    float denom = nh * nh * (a2 - 1.0) + 1.0;
    float D = a2 / (PI * denom * denom);
    vec3 color = nl * radiance * ((1.0 - F) * c_diff / PI + F * G * D / (4.0 * nl * nv + 0.001));
    color += base_color.rgb * ambient_light;
    vec3 x = clamp(color, 0.0, 1.0);
    vec3 r2 = sqrt(x);
    vec3 r4 = sqrt(r2);
    frag_color = vec4(clamp(r4 * (0.037627 - 0.499028 * r2 - 0.080886 * x) + 1.244255 * r2 + 0.298011 * x,
                            0.0, 1.0), clamp(base_color.a, 0.0, 1.0));
}
"""
_FRAGMENT_SHADER_NAME = "synth_render_mesh.frag"
# pyrender defines the fragment shader above handles; with any other (normal, occlusion, emissive or
# metallic-roughness textures, vertex colours, shadows, glossy materials) pyrender's own mesh.frag is used.
_FRAGMENT_SHADER_DEFINES = {"NORMAL_LOC", "TEXCOORD_0_LOC", "INST_M_LOC", "HAS_BASE_COLOR_TEX", "USE_METALLIC_MATERIAL",
                            "MAX_DIRECTIONAL_LIGHTS", "MAX_SPOT_LIGHTS", "MAX_POINT_LIGHTS"}


@functools.lru_cache(maxsize=None)
def _program_cache_class():
    """pyrender ``ShaderProgramCache`` subclass that serves :data:`_FRAGMENT_SHADER` instead of mesh.frag
    (with pyrender's mesh.vert).  Defined on first use: importing this module imports no pyrender."""
    from pyrender.shader_program import ShaderProgram, ShaderProgramCache

    class SourceProgram(ShaderProgram):
        def _load(self, shader_filename):
            if os.path.basename(shader_filename) != _FRAGMENT_SHADER_NAME:
                return super()._load(shader_filename)
            header = "".join(f"#define {name} {value}\n" for name, value in sorted(self.defines.items()))
            return _FRAGMENT_SHADER.replace("\n", "\n" + header, 1)

    class ProgramCache(ShaderProgramCache):
        """One per renderer, hence per context: programs are keyed by shaders and defines only.  (pyrender's
        key also holds ``OpenGL.contextdata.getContext()``, which on OSMesa is a new pointer object that
        compares unequal each time, so its cache never hit there and recompiled every program each frame.)"""

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            defines = dict(defines or {})
            ours = (vertex_shader == "mesh.vert" and fragment_shader == "mesh.frag" and geometry_shader is None
                    and {"NORMAL_LOC", "USE_METALLIC_MATERIAL"} <= set(defines) <= _FRAGMENT_SHADER_DEFINES
                    and ("TEXCOORD_0_LOC" in defines or "HAS_BASE_COLOR_TEX" not in defines))
            if ours:
                fragment_shader = _FRAGMENT_SHADER_NAME
            key = (vertex_shader, fragment_shader, geometry_shader, *sorted(defines.items()))
            if key not in self._program_cache:  # clear() deletes them all
                paths = [None if name is None else os.path.join(self.shader_dir, name)
                         for name in (vertex_shader, fragment_shader, geometry_shader)]
                self._program_cache[key] = (SourceProgram if ours else ShaderProgram)(
                    vertex_shader=paths[0], fragment_shader=paths[1], geometry_shader=paths[2], defines=defines)
            return self._program_cache[key]

    return ProgramCache


# One pyrender OffscreenRenderer (an OpenGL context with compiled shaders and framebuffers, ~0.1-0.2 s to
# make) per process and frame size, reused by every render_frames call; each call draws its own Scene.
# Keyed by pid: a forked child must not touch its parent's contexts (see _after_fork_in_child).
_RENDERERS: dict[tuple[int, int, int], object] = {}  # (pid, height, width) -> pyrender.OffscreenRenderer
_RENDER_LOCK = threading.Lock()  # one thread at a time draws; a context is released after each call
_INHERITED_GL: list[int] = []  # pids of ancestors whose renderers a forked child dropped


def _abandon(renderer) -> None:
    """Make a renderer's delete paths no-ops (``OffscreenRenderer.__del__``, ``Renderer.__del__`` and
    ``Platform.__del__`` would otherwise free GL names, or call eglTerminate, in whatever context is
    current when it is garbage-collected -- possibly another renderer's)."""
    renderer.delete = lambda: None
    if getattr(renderer, "_renderer", None) is not None:
        renderer._renderer.delete = lambda: None
    if getattr(renderer, "_platform", None) is not None:
        renderer._platform.delete_context = lambda: None


def _after_fork_in_child() -> None:
    # The parent's contexts are neither used nor destroyed here: either can hang on llvmpipe state (its
    # rasterizer threads) that fork() did not copy -- and so does making a new context (measured on EGL and
    # OSMesa), hence the error in render_frames.  The lock may have been held by a parent thread.
    global _RENDER_LOCK
    _RENDER_LOCK = threading.Lock()
    for key in [key for key in _RENDERERS if key[0] != os.getpid()]:
        _abandon(_RENDERERS.pop(key))
        if key[0] not in _INHERITED_GL:
            _INHERITED_GL.append(key[0])


def _delete_renderers_at_exit() -> None:
    # before interpreter teardown, while pyrender and PyOpenGL still work; on EGL the first delete()
    # terminates the display, so the others fail (quietly) and are then abandoned
    for key in [key for key in _RENDERERS if key[0] == os.getpid()]:
        renderer = _RENDERERS.pop(key)
        try:
            renderer.delete()
        except Exception:  # the process is ending; a driver that cannot tear down cleanly changes nothing
            pass
        _abandon(renderer)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
atexit.register(_delete_renderers_at_exit)


def _mark_context(renderer) -> None:
    """Store 16 random bytes in a buffer of the renderer's (current) context, see :func:`_context_is_ours`."""
    from OpenGL import GL

    token = os.urandom(16)
    name = int(GL.glGenBuffers(1))
    GL.glBindBuffer(GL.GL_COPY_READ_BUFFER, name)
    GL.glBufferData(GL.GL_COPY_READ_BUFFER, len(token), np.frombuffer(token, dtype=np.uint8), GL.GL_STATIC_DRAW)
    GL.glBindBuffer(GL.GL_COPY_READ_BUFFER, 0)
    renderer._synth_token = (name, token)


def _context_is_ours(renderer) -> bool:
    """Make the renderer's context current; False if it no longer exists.

    Trap: on EGL all contexts of a process share one display, and any pyrender ``OffscreenRenderer.delete()``
    (also run by its ``__del__``) calls eglTerminate, which destroys them all.  Then eglMakeCurrent fails or,
    if a context made since got the freed handle, succeeds on someone else's context: the token buffer of
    :func:`_mark_context` tells the two apart.
    """
    from OpenGL import GL

    name, token = renderer._synth_token
    try:
        renderer._platform.make_current()
        if not GL.glIsBuffer(name):
            return False
        GL.glBindBuffer(GL.GL_COPY_READ_BUFFER, name)
        stored = GL.glGetBufferSubData(GL.GL_COPY_READ_BUFFER, 0, len(token))
        GL.glBindBuffer(GL.GL_COPY_READ_BUFFER, 0)
    except Exception:
        return False
    return np.asarray(stored, dtype=np.uint8).tobytes() == token


def _release_context(renderer) -> None:
    """Detach the renderer's EGL context from this thread so that another thread can make it current
    (EGL refuses a context current in another thread; OSMesa has no such rule)."""
    platform = renderer._platform
    if getattr(platform, "_egl_display", None) is not None:
        from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglMakeCurrent

        try:
            eglMakeCurrent(platform._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
        except Exception:  # display terminated meanwhile: nothing is current; the next call makes a new renderer
            pass


def _offscreen_renderer(pyrender, height: int, width: int):
    """This process's OffscreenRenderer for (height, width), current in this thread; made on first use, or
    again if its context was destroyed (see :func:`_context_is_ours`).  Call with _RENDER_LOCK held."""
    key = (os.getpid(), height, width)
    renderer = _RENDERERS.get(key)
    if renderer is not None:
        if _context_is_ours(renderer):
            return renderer
        _abandon(_RENDERERS.pop(key))
    try:
        renderer = pyrender.OffscreenRenderer(viewport_width=width, viewport_height=height)
    except Exception as exc:
        raise RuntimeError(f"cannot create an offscreen OpenGL context on {os.environ.get('PYOPENGL_PLATFORM')!r} "
                           f"({type(exc).__name__}: {exc}); in a fresh process try {GL_PLATFORM_ENV}=osmesa") from exc
    renderer._renderer._program_cache = _program_cache_class()()
    _mark_context(renderer)
    _RENDERERS[key] = renderer
    return renderer


#: Surface arrays (see :func:`_mesh_arrays`) of this many recent mesh lists are kept.
_MESH_CACHE_SIZE = 64
_MESH_CACHE: collections.OrderedDict = collections.OrderedDict()


def _mesh_digest(mesh: trimesh.Trimesh) -> bytes:
    digest = hashlib.blake2b(digest_size=16)
    for array in (mesh.vertices, mesh.faces, mesh.face_normals):
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.data)
    return digest.digest()


def _mesh_arrays(meshes: Sequence[trimesh.Trimesh], *, with_uv: bool):
    """:func:`_surface_arrays` of meshes drawn as one primitive (their triangles in order): float32 positions
    (m, 3), normals (m, 3) and, if asked, UVs (m, 2), and uint32 indices (k, 3) (uv None without).

    Cached by mesh content (:data:`_MESH_CACHE_SIZE` entries, least recently used dropped): clips reuse
    shapes and scenery, and the crease split is most of a clip's set-up time.  The arrays are read-only.
    """
    key = (tuple(_mesh_digest(mesh) for mesh in meshes), with_uv)
    if key in _MESH_CACHE:
        _MESH_CACHE.move_to_end(key)
        return _MESH_CACHE[key]
    parts = [_surface_arrays(mesh, with_uv=with_uv) for mesh in meshes]
    starts = np.cumsum([0] + [len(p[0]) for p in parts])
    positions = np.concatenate([p[0] for p in parts]).astype(np.float32)
    normals = np.concatenate([p[1] for p in parts]).astype(np.float32)
    indices = np.concatenate([p[2] + start for p, start in zip(parts, starts)]).astype(np.uint32)
    uv = np.concatenate([p[3] for p in parts]).astype(np.float32) if with_uv else None
    arrays = (positions, normals, indices, uv)
    for array in arrays:
        if array is not None:
            array.setflags(write=False)
    _MESH_CACHE[key] = arrays
    while len(_MESH_CACHE) > _MESH_CACHE_SIZE:
        _MESH_CACHE.popitem(last=False)
    return arrays


def _make_mesh(pyrender, meshes: Sequence[trimesh.Trimesh], *, color_srgb, roughness: float, metallic: float,
               texture: np.ndarray | None):
    """A pyrender Mesh of one primitive drawing ``meshes`` with one material (a new Mesh per call: its GL
    buffers belong to the renderer that first draws it; the vertex arrays are shared, see _mesh_arrays)."""
    positions, normals, indices, uv = _mesh_arrays(meshes, with_uv=texture is not None)
    base = np.ones(4)
    base[:3] = _srgb_to_linear(color_srgb)
    material = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=base if texture is None else np.ones(4),
        metallicFactor=float(metallic), roughnessFactor=float(roughness), doubleSided=True,
        baseColorTexture=None if texture is None else pyrender.Texture(source=texture, source_channels="RGB"),
    )
    primitive = pyrender.Primitive(positions=positions, normals=normals, indices=indices, texcoord_0=uv,
                                   material=material)
    return pyrender.Mesh(primitives=[primitive])


def _light_pose(camera: np.ndarray) -> np.ndarray:
    """Pose of the directional key light (it shines along its -z): from above, behind and to the
    left of the camera, tilted 60 degrees down from the horizon, so faces seen by the camera are lit."""
    forward = -camera[:3, 2]
    horizontal = forward - forward[2] * np.array([0.0, 0.0, 1.0])
    if np.linalg.norm(horizontal) < 1e-6:
        horizontal = camera[:3, 1] - camera[:3, 1][2] * np.array([0.0, 0.0, 1.0])
    horizontal /= np.linalg.norm(horizontal)
    side = np.cross(horizontal, [0.0, 0.0, 1.0])
    direction = 0.5 * horizontal + 0.3 * side - np.tan(np.radians(60.0)) * np.array([0.0, 0.0, 1.0])
    direction /= np.linalg.norm(direction)
    return camera_pose(camera_position_m=np.zeros(3), camera_look_at_m=direction)


def render_frames(*, objects: Sequence[RenderObject], static_meshes: Sequence[trimesh.Trimesh],
                  times_s: np.ndarray, positions_m: np.ndarray, rotations: np.ndarray,
                  camera_position_m, camera_look_at_m, fov_deg: float, duration_s: float,
                  fps: float = 30.0, resolution=(224, 224), appearance: str = "textured",
                  platform: str | None = None, frame_indices: Sequence[int] | None = None) -> np.ndarray:
    """Render the frames of a simulated clip.

    Parameters
    ----------
    objects : sequence of RenderObject, length n_objects
        Meshes in their body frames and their materials.
    static_meshes : sequence of trimesh.Trimesh
        Scenery (floor, ramp, table, walls) in the world frame, metres.
    times_s : (n_steps,) float
        Simulation sample times, strictly increasing (from 0).
    positions_m : (n_steps, n_objects, 3) float
        Centre-of-mass positions in the world frame (z up).
    rotations : (n_steps, n_objects, 3, 3) float
        Body-to-world rotation matrices.
    camera_position_m, camera_look_at_m : (3,) float
    fov_deg : float in (0, 180)
        Vertical field of view.
    duration_s : float > 0
        Clip length; ``n_frames = round(duration_s * fps)``.
    fps : float > 0, default=30.0
        Frame rate (the paper renders at 30 fps).
    resolution : (height_px, width_px), default=(224, 224)
    appearance : {'textured', 'textureless', 'silhouette'}, default='textured'
        See the module docstring.
    platform : {'egl', 'osmesa'} or None
        OpenGL platform (see :func:`gl_platform`; fixed once OpenGL is imported in a process).
    frame_indices : sequence of int in [0, n_frames), optional
        Render only these frames (in this order), e.g. the one frame a visual model looks at;
        each is the same image as in the full video.

    Returns
    -------
    frames : (n_frames, height, width, 3) uint8 (``(len(frame_indices), ...)`` when given)
        Frame ``k`` shows the scene at ``t = k / fps``, with poses interpolated between simulation
        samples (:func:`interpolate_poses`) and held at the last sample after the simulation ended
        (a frame whose poses equal the previous frame's is copied, not drawn again).
        Silhouette frames contain only 0 and 255, equal in the three channels.  Equal inputs give equal
        bytes, whatever was rendered before in the process.

    Raises
    ------
    RuntimeError
        No OpenGL context can be made, or this process was forked from one that had rendered.
    """
    if appearance not in APPEARANCES:
        raise RenderError(f"'appearance' must be one of {APPEARANCES}; got {appearance!r}")
    objects = list(objects)
    for i, obj in enumerate(objects):
        if not isinstance(obj, RenderObject):
            raise RenderError(f"'objects[{i}]' must be a RenderObject; got {type(obj).__name__}")
    statics = list(static_meshes)
    for i, mesh in enumerate(statics):
        if not isinstance(mesh, trimesh.Trimesh):
            raise RenderError(f"'static_meshes[{i}]' must be a trimesh.Trimesh; got {type(mesh).__name__}")
        if not np.all(np.isfinite(mesh.vertices)):
            raise RenderError(f"'static_meshes[{i}]' has non-finite vertices")
    height, width = _resolution(resolution)
    fov = _positive("fov_deg", fov_deg, upper=180.0)
    cam = camera_pose(camera_position_m=camera_position_m, camera_look_at_m=camera_look_at_m)
    times, pos, rot = _check_trajectories(times_s, positions_m, rotations, len(objects))
    query = frame_times_s(duration_s=duration_s, fps=fps)
    if frame_indices is not None:
        chosen = np.asarray(frame_indices)
        if (chosen.ndim != 1 or len(chosen) == 0 or not np.issubdtype(chosen.dtype, np.integer)
                or chosen.min() < 0 or chosen.max() >= len(query)):
            raise RenderError(f"'frame_indices' must be a non-empty list of integers in [0, {len(query)}); "
                              f"got {list(frame_indices)!r}")
        query = query[chosen]
    frame_pos, frame_rot = interpolate_poses(times_s=times, positions_m=pos, rotations=rot, query_times_s=query)

    if _INHERITED_GL:
        raise RuntimeError(
            f"render_frames in a process (pid {os.getpid()}) forked from one that had rendered (pid "
            f"{_INHERITED_GL[0]}): OpenGL contexts (EGL / OSMesa llvmpipe threads) do not survive fork(), and "
            f"making one here hangs.  Start workers with the 'spawn' (or 'forkserver') multiprocessing context.")
    pyrender, _ = _import_pyrender(platform)
    silhouette = appearance == "silhouette"
    background = np.zeros(3) if silhouette else _srgb_to_linear(BACKGROUND_COLOR_SRGB)
    scene = pyrender.Scene(bg_color=np.append(background, 1.0), ambient_light=np.full(3, AMBIENT_LIGHT))
    object_nodes = []
    for obj in objects:
        if appearance == "textured":
            look = MATERIAL_APPEARANCE[obj.material]
            mesh = _make_mesh(pyrender, [obj.mesh], color_srgb=look.base_color_srgb, roughness=look.roughness,
                              metallic=look.metallic, texture=_texture_image(obj.material))
        else:
            mesh = _make_mesh(pyrender, [obj.mesh], color_srgb=TEXTURELESS_COLOR_SRGB,
                              roughness=TEXTURELESS_ROUGHNESS, metallic=0.0, texture=None)
        object_nodes.append(scene.add(mesh, pose=np.eye(4)))
    # all scenery in one primitive (one draw call, in list order): it shares a pose and a material.  Separate
    # nodes at one distance were drawn in set order, which varied between runs where scenery pieces touch.
    static_nodes = [scene.add(_make_mesh(pyrender, statics, color_srgb=SCENERY_COLOR_SRGB,
                                         roughness=SCENERY_ROUGHNESS, metallic=0.0, texture=None))] if statics else []
    scene.add(pyrender.PerspectiveCamera(yfov=math.radians(fov), znear=Z_NEAR_M, aspectRatio=width / height),
              pose=cam)
    if silhouette:
        flags = pyrender.RenderFlags.SEG
        seg_node_map = {node: 255 for node in object_nodes}
        seg_node_map.update({node: 0 for node in static_nodes})  # drawn black: they still occlude objects
    else:
        scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=KEY_LIGHT_INTENSITY), pose=_light_pose(cam))
        flags, seg_node_map = pyrender.RenderFlags.NONE, None

    frames = np.empty((query.size, height, width, 3), dtype=np.uint8)
    with _RENDER_LOCK:
        renderer = _offscreen_renderer(pyrender, height, width)
        try:
            for k in range(query.size):
                if k and np.array_equal(frame_pos[k], frame_pos[k - 1]) and np.array_equal(frame_rot[k], frame_rot[k - 1]):
                    frames[k] = frames[k - 1]  # nothing moved (e.g. everything rests): the same image
                    continue
                for j, node in enumerate(object_nodes):
                    pose = np.eye(4)  # a new array each time: the node keeps a reference to it
                    pose[:3, :3] = frame_rot[k, j]
                    pose[:3, 3] = frame_pos[k, j]
                    scene.set_pose(node, pose)
                color, _ = renderer.render(scene, flags=flags, seg_node_map=seg_node_map)
                color = np.asarray(color)[:, :, :3]
                if silhouette:
                    frames[k] = np.where(color[:, :, :1] > 127, 255, 0).astype(np.uint8)
                else:
                    frames[k] = color
        finally:
            _release_context(renderer)
    return frames


# ---------------------------------------------------------------------------------------------
# Video
# ---------------------------------------------------------------------------------------------

#: Sampling rates the AAC encoder accepts (ISO/IEC 14496-3 sampling frequency index table).
AAC_SAMPLE_RATES_HZ = (96000, 88200, 64000, 48000, 44100, 32000, 24000, 22050, 16000, 12000, 11025, 8000, 7350)


def _fps_fraction(fps: float) -> Fraction:
    return Fraction(fps).limit_denominator(1001)


def write_video(path: str | Path, frames: np.ndarray, *, fps: float, audio: np.ndarray | None = None,
                sample_rate_hz: int | None = None, crf: int = 18) -> Path:
    """Write frames (and optionally a mono audio track) to an mp4: H.264 yuv420p + AAC, muxed with PyAV.

    Parameters
    ----------
    path : str or Path
        Output file (``.mp4``); parent folders are created.  Written to a temporary name in the same
        folder and renamed, so the file is either complete or absent.
    frames : (n_frames, height, width, 3) uint8
        RGB frames; height and width must be even (yuv420p halves the chroma resolution).
    fps : float > 0
        Frame rate (30 in the paper).
    audio : (n_samples,) float, optional
        Mono samples in [-1, 1] (for example ``synth.audio.normalize_peak`` output); encoded as AAC.
        The streams are not trimmed to each other.
    sample_rate_hz : int, required with ``audio``
        One of :data:`AAC_SAMPLE_RATES_HZ`.
    crf : int in [0, 51], default=18
        x264 constant rate factor (lower = better quality, larger file).

    Returns
    -------
    Path
        ``path``.  All inputs are checked before anything is written.
    """
    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] < 1:
        raise RenderError(f"'frames' must have shape (n_frames, height, width, 3) with n_frames >= 1; "
                          f"got {frames.shape}")
    if frames.dtype != np.uint8:
        raise RenderError(f"'frames' must be uint8; got {frames.dtype}")
    n_frames, height, width, _ = frames.shape
    if height % 2 or width % 2:
        raise RenderError(f"'frames' height and width must be even for H.264 yuv420p; got {height}x{width}")
    fps = _positive("fps", fps)
    if isinstance(crf, bool) or not isinstance(crf, (int, np.integer)) or not 0 <= crf <= 51:
        raise RenderError(f"'crf' must be an integer in [0, 51]; got {crf!r}")
    samples = None
    if audio is not None:
        samples = np.asarray(audio)
        if samples.ndim != 1 or samples.size == 0:
            raise RenderError(f"'audio' must be mono with shape (n_samples,), n_samples >= 1; got {samples.shape}")
        if not np.issubdtype(samples.dtype, np.floating):
            raise RenderError(f"'audio' must be floating point in [-1, 1]; got dtype {samples.dtype}")
        if not np.all(np.isfinite(samples)):
            raise RenderError("'audio' contains NaN or Inf")
        peak = float(np.max(np.abs(samples)))
        if peak > 1.0:
            raise RenderError(f"'audio' must lie in [-1, 1] (it would clip); peak |x| = {peak:.4g}; "
                              f"scale it, e.g. with synth.audio.normalize_peak")
        samples = samples.astype(np.float32)
        if sample_rate_hz is None or isinstance(sample_rate_hz, bool) or int(sample_rate_hz) != sample_rate_hz \
                or int(sample_rate_hz) not in AAC_SAMPLE_RATES_HZ:
            raise RenderError(f"'sample_rate_hz' must be one of {AAC_SAMPLE_RATES_HZ} with 'audio'; "
                              f"got {sample_rate_hz!r}")
        sample_rate_hz = int(sample_rate_hz)
    elif sample_rate_hz is not None:
        raise RenderError("'sample_rate_hz' given without 'audio'")

    from .cache import temporary_sibling

    path = Path(path)
    tmp = temporary_sibling(path, ".mp4.tmp")
    try:
        with av.open(tmp, mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
            video = container.add_stream("libx264", rate=_fps_fraction(fps))
            video.width, video.height, video.pix_fmt = width, height, "yuv420p"
            video.options = {"crf": str(int(crf))}
            sound = None
            if samples is not None:
                sound = container.add_stream("aac", rate=sample_rate_hz, layout="mono")
            for k in range(n_frames):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[k]), format="rgb24")
                container.mux(video.encode(frame))
            container.mux(video.encode(None))
            if sound is not None:
                block = 1024  # one AAC frame
                for start in range(0, samples.size, block):
                    chunk = samples[None, start:start + block]
                    frame = av.AudioFrame.from_ndarray(np.ascontiguousarray(chunk), format="fltp", layout="mono")
                    frame.sample_rate = sample_rate_hz
                    frame.time_base = Fraction(1, sample_rate_hz)
                    frame.pts = start
                    container.mux(sound.encode(frame))
                container.mux(sound.encode(None))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
