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
    texture-less videos for material recognition (Sec. 6.3) so that appearance carries
    no material label.  Two renders of one scene that differ only in materials are
    pixel-identical.
``'silhouette'``
    Binary object masks: 255 where an object is visible, 0 elsewhere (background and
    scenery), identical in R, G and B.  Drawn unlit and without multisampling
    (pyrender's ``RenderFlags.SEG``) and thresholded.  Scenery is drawn black but still
    writes depth, so a table leg in front of an object hides that part of its mask,
    as the background subtraction of the paper's Sec. 7.2 would.

Scenery (``static_meshes``) is drawn in :data:`SCENERY_COLOR_SRGB` in the first two modes;
lighting is one directional light from above and behind the camera plus ambient light (no
shadows, no environment reflections: metals show their colour through the ambient term and
a specular highlight).  Shading is pyrender's metallic-roughness model with a fragment shader of
this module in place of pyrender's general ``mesh.frag`` (served through pyrender's shader program
cache; it was most of a frame's time on llvmpipe): the same formula for one directional light, with
a polynomial fit of the output gamma (at most one 8-bit level from pyrender's).  On EGL shaded frames
are anti-aliased (pyrender's 4x MSAA framebuffer); OSMesa has no framebuffer objects in pyrender, so
its shaded frames are aliased.  Silhouettes are not anti-aliased on either.

Each call draws its own ``Scene`` with this process's renderer for the frame size (:mod:`.gl`: the OpenGL
platform, one ``OffscreenRenderer`` per process and frame size, threads taking turns), so equal inputs give
equal bytes whatever the process rendered before.  Video files: :mod:`.video`.

Camera
------
A pinhole looking from ``camera_position_m`` at ``camera_look_at_m`` with world ``+z`` up
(``+y`` is used as the up hint when looking straight up or down), vertical field of view
``fov_deg``, square pixels.  :func:`project_points` is the same projection: pixel ``(x, y)``
with x to the right and y down, and the centre of pixel ``[row i, column j]`` at
``(x, y) = (j, i)`` (so the mean of a mask's column/row indices compares directly).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import math
import zlib
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation, Slerp

from ..config import check_positive, check_resolution, check_vector3
from ..errors import RenderError
from . import gl
from .gl import GL_PLATFORMS, RenderPlatformWarning, gl_platform

__all__ = [
    "RenderObject",
    "MaterialAppearance",
    "MATERIAL_APPEARANCE",
    "TEXTURELESS_COLOR_SRGB",
    "SCENERY_COLOR_SRGB",
    "APPEARANCES",
    "GL_PLATFORMS",
    "RenderError",
    "RenderPlatformWarning",
    "gl_platform",
    "camera_pose",
    "frame_times_s",
    "interpolate_poses",
    "project_points",
    "render_frames",
]

APPEARANCES = ("textured", "textureless", "silhouette")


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
# Input checks
# ---------------------------------------------------------------------------------------------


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


def frame_times_s(*, duration_s: float, fps: float = 30.0) -> np.ndarray:
    """Times of the video frames, ``k / fps`` for ``k = 0 .. n_frames - 1``, shape (n_frames,).

    ``n_frames = round(duration_s * fps)`` (halves round up); at least one frame is required.
    """
    duration_s = check_positive("duration_s", duration_s, error=RenderError)
    fps = check_positive("fps", fps, error=RenderError)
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
    out_rot = np.empty((query.size, rot.shape[1], 3, 3))
    if n_steps > 1:  # one slerp per object along its samples (scipy takes the shorter arc, as a 3-D rotation does)
        clipped = np.clip(query, times[0], times[-1])
        for j in range(rot.shape[1]):
            out_rot[:, j] = Slerp(times, Rotation.from_matrix(rot[:, j]))(clipped).as_matrix()
    exact = alpha == 0.0  # keep recorded matrices bit for bit where no interpolation is needed
    out_rot[exact] = rot[lower[exact]]
    return out_pos, out_rot


def camera_pose(*, camera_position_m, camera_look_at_m) -> np.ndarray:
    """Camera-to-world matrix (4, 4) of a look-at camera with world +z up (OpenGL axes:
    camera x right, y up, looking along -z).  Looking straight up or down uses +y as up hint."""
    eye = check_vector3("camera_position_m", camera_position_m, error=RenderError)
    target = check_vector3("camera_look_at_m", camera_look_at_m, error=RenderError)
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
    height, width = check_resolution(resolution, error=RenderError)
    fov = check_positive("fov_deg", fov_deg, upper=180.0, error=RenderError)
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
                  platform: str | None = None, frame_indices: Sequence[int] | None = None,
                  camera_offsets_m: np.ndarray | None = None, key_light_scale: float = 1.0,
                  light_color_srgb=(1.0, 1.0, 1.0), backdrop: np.ndarray | None = None) -> np.ndarray:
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
    camera_offsets_m : (n_frames, 3) float, optional
        A moving camera: frame ``k``'s camera is at ``camera_position_m + camera_offsets_m[k]``, still
        looking at ``camera_look_at_m`` (one row per frame of the whole clip, also with ``frame_indices``).
    key_light_scale : float > 0, default=1.0
        The key light's intensity, relative to :data:`KEY_LIGHT_INTENSITY`.
    light_color_srgb : (3,) floats in [0, 1], default=(1, 1, 1)
        The key and ambient light's colour.
    backdrop : (height, width, 3) uint8, optional
        An image drawn wherever no geometry is (in place of the uniform background colour), e.g. a
        textured wall.  Not for silhouettes.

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
    height, width = check_resolution(resolution, error=RenderError)
    fov = check_positive("fov_deg", fov_deg, upper=180.0, error=RenderError)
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
    camera_poses = None
    if camera_offsets_m is not None:
        offsets = np.asarray(camera_offsets_m, dtype=np.float64)
        n_all = len(frame_times_s(duration_s=duration_s, fps=fps))
        if offsets.shape != (n_all, 3) or not np.all(np.isfinite(offsets)):
            raise RenderError(f"'camera_offsets_m' must be finite, of shape ({n_all}, 3) (one row per frame); "
                              f"got {offsets.shape}")
        rows = offsets if frame_indices is None else offsets[np.asarray(frame_indices)]
        base = np.asarray(camera_position_m, dtype=np.float64)
        camera_poses = [camera_pose(camera_position_m=base + row, camera_look_at_m=camera_look_at_m) for row in rows]
    key_scale = check_positive("key_light_scale", key_light_scale, error=RenderError)
    light_color = np.asarray(light_color_srgb, dtype=np.float64)
    if light_color.shape != (3,) or not np.all((light_color >= 0) & (light_color <= 1)):
        raise RenderError(f"'light_color_srgb' must be 3 values in [0, 1]; got {light_color_srgb!r}")
    if backdrop is not None:
        backdrop = np.asarray(backdrop)
        if appearance == "silhouette":
            raise RenderError("'backdrop' does not apply to silhouettes")
        if backdrop.dtype != np.uint8 or backdrop.shape != (height, width, 3):
            raise RenderError(f"'backdrop' must be uint8 of shape ({height}, {width}, 3); got {backdrop.dtype} "
                              f"{backdrop.shape}")

    gl.check_not_forked("render_frames")
    pyrender, _ = gl.import_pyrender(platform)
    silhouette = appearance == "silhouette"
    background = np.zeros(3) if silhouette else _srgb_to_linear(BACKGROUND_COLOR_SRGB)
    light_linear = _srgb_to_linear(light_color)
    scene = pyrender.Scene(bg_color=np.append(background, 1.0), ambient_light=AMBIENT_LIGHT * light_linear)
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
    camera_node = scene.add(pyrender.PerspectiveCamera(yfov=math.radians(fov), znear=Z_NEAR_M,
                                                       aspectRatio=width / height), pose=cam)
    if silhouette:
        flags = pyrender.RenderFlags.SEG
        seg_node_map = {node: 255 for node in object_nodes}
        seg_node_map.update({node: 0 for node in static_nodes})  # drawn black: they still occlude objects
    else:
        scene.add(pyrender.DirectionalLight(color=light_linear, intensity=KEY_LIGHT_INTENSITY * key_scale),
                  pose=_light_pose(cam))
        flags, seg_node_map = pyrender.RenderFlags.NONE, None

    frames = np.empty((query.size, height, width, 3), dtype=np.uint8)
    with gl.current_renderer(pyrender, height, width) as renderer:
        for k in range(query.size):
            if (k and np.array_equal(frame_pos[k], frame_pos[k - 1]) and np.array_equal(frame_rot[k], frame_rot[k - 1])
                    and (camera_poses is None or np.array_equal(camera_poses[k], camera_poses[k - 1]))):
                frames[k] = frames[k - 1]  # nothing moved (e.g. everything rests): the same image
                continue
            if camera_poses is not None:
                scene.set_pose(camera_node, camera_poses[k])
            for j, node in enumerate(object_nodes):
                pose = np.eye(4)  # a new array each time: the node keeps a reference to it
                pose[:3, :3] = frame_rot[k, j]
                pose[:3, 3] = frame_pos[k, j]
                scene.set_pose(node, pose)
            color, depth = renderer.render(scene, flags=flags, seg_node_map=seg_node_map)
            color = np.asarray(color)[:, :, :3]
            if silhouette:
                frames[k] = np.where(color[:, :, :1] > 127, 255, 0).astype(np.uint8)
            elif backdrop is not None:
                frames[k] = np.where((np.asarray(depth) > 0)[:, :, None], color, backdrop)
            else:
                frames[k] = color
    return frames


