"""The reuse behind synth.image.render's speed: one pyrender OffscreenRenderer per process and frame size, this
module's fragment shader in pyrender's program cache, vertex arrays cached by mesh content.

Correctness only (no timings): a clip's frames must not depend on what the process rendered before, must
survive other pyrender renderers in the process, threads and fork(), and must stay close to pyrender's own
mesh.frag, which the shader of synth.image.render replaces.
"""

from __future__ import annotations

import collections
import os
import threading
import time

import numpy as np
import pytest
import trimesh

from synth.image import gl, render
from synth.image.render import APPEARANCES, RenderObject, render_frames

CAMERA_A = dict(camera_position_m=(2.0, -1.0, 1.0), camera_look_at_m=(0.0, 0.0, 0.2), fov_deg=35.0)
CAMERA_B = dict(camera_position_m=(-1.2, -1.6, 0.9), camera_look_at_m=(0.1, 0.0, 0.3), fov_deg=50.0)


def _rot_z(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _floor():
    floor = trimesh.creation.box(extents=(4.0, 4.0, 0.02))
    floor.apply_translation((0.0, 0.0, -0.01))
    return floor


def _scene_a(appearance, resolution=(64, 64), **options):
    """A box and a sphere moving and turning over a floor and beside a wall (two scenery meshes): 6 frames."""
    wall = trimesh.creation.box(extents=(0.02, 1.0, 0.5))
    wall.apply_translation((-0.5, 0.0, 0.25))
    objects = [RenderObject(trimesh.creation.box(extents=(0.15, 0.1, 0.12)), "steel"),
               RenderObject(trimesh.creation.icosphere(subdivisions=2, radius=0.08), "oak")]
    start = np.array([[0.0, 0.0, 0.06], [0.2, 0.25, 0.08]])
    end = np.array([[-0.15, 0.1, 0.3], [0.25, 0.05, 0.08]])
    rotations = np.stack([np.stack([np.eye(3), np.eye(3)]), np.stack([_rot_z(1.1), _rot_z(-0.4)])])
    return render_frames(objects=objects, static_meshes=[_floor(), wall], times_s=np.array([0.0, 0.2]),
                         positions_m=np.stack([start, end]), rotations=rotations, duration_s=0.2,
                         resolution=resolution, appearance=appearance, **CAMERA_A, **options)


def _scene_b(appearance, resolution=(48, 80)):
    """Other meshes, materials, scenery, camera and size than _scene_a."""
    objects = [RenderObject(trimesh.creation.cylinder(radius=0.05, height=0.2), "glass"),
               RenderObject(trimesh.creation.capsule(height=0.1, radius=0.04), "marble"),
               RenderObject(trimesh.creation.box(extents=(0.3, 0.05, 0.05)), "wood")]
    positions = np.array([[[0.0, 0.0, 0.1], [0.2, -0.1, 0.09], [-0.2, 0.2, 0.03]]])
    return render_frames(objects=objects, static_meshes=[_floor()], times_s=np.array([0.0]),
                         positions_m=positions, rotations=np.broadcast_to(np.eye(3), (1, 3, 3, 3)),
                         duration_s=0.1, resolution=resolution, appearance=appearance, **CAMERA_B)


def _renderer(resolution):
    return gl._RENDERERS[(os.getpid(), *resolution)]


# --------------------------------------------------------------------------------------------- reuse


@pytest.mark.parametrize("appearance", APPEARANCES)
def test_frames_do_not_depend_on_earlier_renders(appearance):
    first = _scene_a(appearance)
    assert first.shape == (6, 64, 64, 3) and first.dtype == np.uint8
    for other in APPEARANCES:  # other scenes, sizes and appearances in between, on this size's renderer too
        _scene_b(other)
        _scene_b(other, resolution=(64, 64))
    np.testing.assert_array_equal(_scene_a(appearance), first)
    np.testing.assert_array_equal(_scene_a(appearance, frame_indices=[4, 1]), first[[4, 1]])


def test_renderer_survives_a_pyrender_renderer_deleted_elsewhere():
    # OffscreenRenderer.delete() calls eglTerminate, which destroys every EGL context of the process:
    # the next render must notice and make a new renderer, with the same result
    before = _scene_a("textured")
    cached = _renderer((64, 64))
    pyrender, _ = gl.import_pyrender(None)
    scene = pyrender.Scene()
    scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.box(extents=(0.1, 0.1, 0.1))))
    scene.add(pyrender.PerspectiveCamera(yfov=0.8), pose=render.camera_pose(camera_position_m=(1.0, 0.0, 0.0),
                                                                               camera_look_at_m=(0.0, 0.0, 0.0)))
    other = pyrender.OffscreenRenderer(32, 32)
    other.render(scene)
    other.delete()
    np.testing.assert_array_equal(_scene_a("textured"), before)
    if render.gl_platform() == "egl":
        assert _renderer((64, 64)) is not cached  # OSMesa contexts are destroyed one by one: nothing to redo
    cached.__del__()  # abandoned: frees nothing in whatever context is current now
    np.testing.assert_array_equal(_scene_a("textured"), before)


def test_a_context_that_is_not_ours_is_replaced():
    # a handle that makes current may name another context made since (see gl._context_is_ours)
    before = _scene_a("textureless")
    cached = _renderer((64, 64))
    name, token = cached._synth_token
    cached._synth_token = (name, bytes(b ^ 0xFF for b in token))
    np.testing.assert_array_equal(_scene_a("textureless"), before)
    assert _renderer((64, 64)) is not cached
    assert cached.delete() is None and cached._renderer.delete() is None  # neutralized


def test_threads_take_turns():
    expected = {appearance: _scene_a(appearance) for appearance in APPEARANCES}
    results, errors = {}, []

    def work(appearance):
        try:
            results[appearance] = [_scene_a(appearance) for _ in range(2)]
        except Exception as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(a,)) for a in APPEARANCES]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not errors, errors
    for appearance in APPEARANCES:
        for frames in results[appearance]:
            np.testing.assert_array_equal(frames, expected[appearance])
    np.testing.assert_array_equal(_scene_a("textured"), expected["textured"])  # and back in this thread


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork()")
def test_forked_child_fails_fast_and_leaves_the_parents_renderer_alone():
    before = _scene_a("silhouette")
    cached = _renderer((64, 64))
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: touches no OpenGL (that would hang on llvmpipe state fork did not copy)
        code = 1
        try:
            os.close(read)
            inherited = not gl._RENDERERS and gl._INHERITED_GL == [os.getppid()]
            try:
                _scene_a("silhouette")
            except RuntimeError as exc:
                if inherited and "forked" in str(exc) and "'spawn'" in str(exc) and cached.delete() is None:
                    code = 0
        finally:
            os.write(write, bytes([code]))
            os._exit(code)
    os.close(write)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        pytest.fail("the forked child hung")
    answer = os.read(read, 1)
    os.close(read)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0 and answer == b"\x00"
    assert _renderer((64, 64)) is cached
    np.testing.assert_array_equal(_scene_a("silhouette"), before)  # the parent's context still works


def test_empty_scene_is_the_background():
    frames = render_frames(objects=[], static_meshes=[], times_s=[0.0], positions_m=np.zeros((1, 0, 3)),
                           rotations=np.zeros((1, 0, 3, 3)), duration_s=0.1, resolution=(16, 16), **CAMERA_A)
    expected = np.round(render._srgb_to_linear(render.BACKGROUND_COLOR_SRGB) * 255)
    assert frames.shape == (3, 16, 16, 3)
    np.testing.assert_array_equal(frames.reshape(-1, 3), np.broadcast_to(expected, (3 * 16 * 16, 3)))


# --------------------------------------------------------------------------------------------- vertex arrays


def test_mesh_arrays_are_cached_by_content():
    a, b = trimesh.creation.icosphere(subdivisions=1), trimesh.creation.icosphere(subdivisions=1)
    positions, normals, indices, uv = render._mesh_arrays([a], with_uv=False)
    assert render._mesh_arrays([b], with_uv=False)[0] is positions  # same content, other object
    assert uv is None and not any(x.flags.writeable for x in (positions, normals, indices))
    assert positions.dtype == normals.dtype == np.float32 and indices.dtype == np.uint32
    expected = render._surface_arrays(a, with_uv=False)
    np.testing.assert_array_equal(positions, expected[0].astype(np.float32))
    np.testing.assert_array_equal(indices, expected[2])
    assert render._mesh_arrays([a], with_uv=True)[3].shape == (3 * len(a.faces), 2)  # with UVs: another entry
    b.vertices = b.vertices * 2.0
    moved = render._mesh_arrays([b], with_uv=False)[0]
    np.testing.assert_allclose(moved, 2.0 * positions, rtol=1e-6)


def test_meshes_of_one_primitive_keep_their_order():
    box, sphere = trimesh.creation.box(), trimesh.creation.icosphere(subdivisions=1)
    positions, normals, indices, _ = render._mesh_arrays([box, sphere], with_uv=False)
    first, second = (render._mesh_arrays([m], with_uv=False) for m in (box, sphere))
    np.testing.assert_array_equal(positions, np.concatenate([first[0], second[0]]))
    np.testing.assert_array_equal(normals, np.concatenate([first[1], second[1]]))
    np.testing.assert_array_equal(indices, np.concatenate([first[2], second[2] + len(first[0])]))


def test_mesh_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(render, "_MESH_CACHE", collections.OrderedDict())
    size = render._MESH_CACHE_SIZE
    meshes = [trimesh.creation.box(extents=(1.0 + i, 1.0, 1.0)) for i in range(size + 10)]
    kept = render._mesh_arrays([meshes[0]], with_uv=False)
    made = {}
    for i, mesh in enumerate(meshes[1:], start=1):
        made[i] = render._mesh_arrays([mesh], with_uv=False)
        assert render._mesh_arrays([meshes[0]], with_uv=False) is kept  # used again: the most recent
        assert len(render._MESH_CACHE) <= size
    assert len(render._MESH_CACHE) == size
    assert render._mesh_arrays([meshes[-1]], with_uv=False) is made[len(meshes) - 1]
    again = render._mesh_arrays([meshes[1]], with_uv=False)  # among the least recently used: dropped
    assert again is not made[1]
    np.testing.assert_array_equal(again[0], made[1][0])
    assert len(render._MESH_CACHE) == size


# --------------------------------------------------------------------------------------------- shader


def test_shaded_renders_use_this_modules_shader_and_silhouettes_pyrenders():
    _scene_a("textured")
    _scene_a("textureless")
    _scene_a("silhouette")
    cache = _renderer((64, 64))._renderer._program_cache
    fragments = sorted(os.path.basename(p.fragment_shader) for p in cache._program_cache.values())
    assert fragments.count(gl._FRAGMENT_SHADER_NAME) == 2  # with and without a base colour texture
    assert "segmentation.frag" in fragments and "mesh.frag" not in fragments


def test_other_materials_fall_back_to_pyrenders_shader():
    _scene_a("textureless")
    renderer = _renderer((64, 64))
    cache = renderer._renderer._program_cache
    with gl._RENDER_LOCK:
        assert gl._context_is_ours(renderer)  # the cache keys programs by the current context
        try:
            ours = cache.get_program("mesh.vert", "mesh.frag", defines={"NORMAL_LOC": 1, "INST_M_LOC": 2,
                                                                           "USE_METALLIC_MATERIAL": 1})
            normal_mapped = cache.get_program("mesh.vert", "mesh.frag", defines={
                "NORMAL_LOC": 1, "INST_M_LOC": 2, "USE_METALLIC_MATERIAL": 1, "HAS_NORMAL_TEX": 1})
            shadowed = cache.get_program("mesh.vert", "mesh.frag", defines={
                "NORMAL_LOC": 1, "INST_M_LOC": 2, "USE_METALLIC_MATERIAL": 1, "DIRECTIONAL_LIGHT_SHADOWS": 1})
        finally:
            gl._release_context(renderer)
    assert os.path.basename(ours.fragment_shader) == gl._FRAGMENT_SHADER_NAME
    assert os.path.basename(normal_mapped.fragment_shader) == "mesh.frag"
    assert os.path.basename(shadowed.fragment_shader) == "mesh.frag"


@pytest.mark.parametrize("appearance", ["textureless", "textured"])
def test_frames_match_pyrenders_shader(appearance):
    # the same frames with pyrender's own ShaderProgramCache (its mesh.frag) on the same renderer
    ours = _scene_a(appearance, resolution=(96, 96)).astype(int)  # also chooses the OpenGL platform
    from pyrender.shader_program import ShaderProgramCache

    renderer = _renderer((96, 96))
    own_cache = renderer._renderer._program_cache
    renderer._renderer._program_cache = pyrenders = ShaderProgramCache()
    try:
        reference = _scene_a(appearance, resolution=(96, 96)).astype(int)
    finally:
        with gl._RENDER_LOCK:
            assert gl._context_is_ours(renderer)
            pyrenders.clear()
            gl._release_context(renderer)
            renderer._renderer._program_cache = own_cache
    difference = np.abs(ours - reference)
    # the gamma fit: measured on llvmpipe, 0.6 % of the values one level off
    assert difference.max() <= 1 and difference.mean() < 0.02, (difference.max(), difference.mean())
    np.testing.assert_array_equal(_scene_a(appearance, resolution=(96, 96)), ours)


@pytest.mark.parametrize("appearance", APPEARANCES)
def test_frames_after_everything_rests_are_copies_of_a_drawn_frame(appearance, monkeypatch):
    """A box slides for 0.5 s and then rests: later frames are copied, and equal a fresh drawing."""
    times = np.linspace(0.0, 0.5, 6)
    positions = np.stack([np.linspace(-0.3, 0.3, 6), np.zeros(6), np.full(6, 0.05)], -1)[:, None]
    rotations = np.stack([_rot_z(a) for a in np.linspace(0.0, 1.0, 6)])[:, None]
    args = dict(objects=[RenderObject(trimesh.creation.box(extents=(0.1, 0.1, 0.1)), "steel")],
                static_meshes=[_floor()], times_s=times, positions_m=positions, rotations=rotations,
                camera_position_m=(1.5, -1.5, 1.0), camera_look_at_m=(0.0, 0.0, 0.0), fov_deg=40.0,
                duration_s=1.0, fps=10.0, resolution=(48, 48), appearance=appearance)
    draws = []
    original = gl._offscreen_renderer

    def counting(*a, **k):
        renderer = original(*a, **k)
        draw = renderer.render
        monkeypatch.setattr(renderer, "render", lambda *ra, **rk: draws.append(1) or draw(*ra, **rk))
        return renderer

    monkeypatch.setattr(gl, "_offscreen_renderer", counting)
    frames = render_frames(**args)
    assert len(frames) == 10 and len(draws) == 6  # frames 0-5 move (t <= 0.5 s), 6-9 hold frame 5's poses
    assert not np.array_equal(frames[4], frames[5])
    monkeypatch.setattr(gl, "_offscreen_renderer", original)
    for k in (5, 7, 9):
        np.testing.assert_array_equal(frames[k], render_frames(**args, frame_indices=[k])[0])
