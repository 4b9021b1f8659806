"""The OpenGL side of rendering: which platform a process uses, and its offscreen renderers.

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

Renderers
---------
Each process keeps one pyrender ``OffscreenRenderer`` (OpenGL context, compiled shaders, framebuffers) per
frame size for all its renders (:func:`current_renderer`); threads take turns.  Its shader program cache
serves this package's fragment shader in place of pyrender's general ``mesh.frag``.  A process forked from
one that has rendered cannot render (OpenGL state does not survive ``fork()``; use 'spawn').
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import importlib.util
import os
import subprocess
import sys
import threading
import warnings

import numpy as np

from ..errors import RenderError

__all__ = ["GL_PLATFORMS", "GL_PLATFORM_ENV", "RenderPlatformWarning", "gl_platform", "import_pyrender",
           "current_renderer", "check_not_forked"]

GL_PLATFORMS = ("egl", "osmesa")
GL_PLATFORM_ENV = "AUDIBLE_SHAPES_GL"


class RenderPlatformWarning(UserWarning):
    """The OpenGL platform differs from the one requested (fallback, or already fixed)."""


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
                    f"OpenGL was imported in this process before synth.image.render chose a platform "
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


def import_pyrender(platform: str | None):
    """pyrender, imported on the chosen platform (see :func:`gl_platform`), and that platform."""
    chosen = gl_platform(platform, _stacklevel=4)  # warnings point at the caller of render_frames
    _preload_triton()
    try:
        import pyrender
    except Exception as exc:  # a missing libOSMesa / libEGL shows up here
        raise RuntimeError(f"cannot import pyrender with PYOPENGL_PLATFORM={chosen!r}: {exc}; see "
                           f"shared/reference/install.md (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri "
                           f"libgbm1 libosmesa6)") from exc
    return pyrender, chosen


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


def check_not_forked(what: str) -> None:
    """Raise RuntimeError in a process forked from one that had rendered (making a context there hangs)."""
    if _INHERITED_GL:
        raise RuntimeError(
            f"{what} in a process (pid {os.getpid()}) forked from one that had rendered (pid "
            f"{_INHERITED_GL[0]}): OpenGL contexts (EGL / OSMesa llvmpipe threads) do not survive fork(), and "
            f"making one here hangs.  Start workers with the 'spawn' (or 'forkserver') multiprocessing context.")


@contextlib.contextmanager
def current_renderer(pyrender, height: int, width: int):
    """This process's OffscreenRenderer for (height, width), current in this thread while the block runs
    (one thread at a time), released afterwards so that another thread can make it current."""
    with _RENDER_LOCK:
        renderer = _offscreen_renderer(pyrender, height, width)
        try:
            yield renderer
        finally:
            _release_context(renderer)
