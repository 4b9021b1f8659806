"""Rendering of simulated scenes (synth.image.render): camera geometry, appearances, timing, mp4 writing.

Renders run headless on Mesa (EGL by default; OSMesa is checked in a subprocess, since the
OpenGL platform is fixed per process).  Resolutions are small except where 224x224 matters.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from synth.image import gl, render
from synth.errors import RenderError
from synth.image.render import RenderObject, project_points, render_frames
from synth.image.video import write_video

REPO = Path(__file__).resolve().parents[1]

CAMERA = dict(camera_position_m=(2.0, -1.0, 1.0), camera_look_at_m=(0.0, 0.0, 0.2), fov_deg=35.0)
#: A small box seen from ~2.3 m: its silhouette centroid differs from the projected centre of mass by
#: perspective and pixel quantization only (measured < 0.1 px at 48-80 px), so half a pixel also
#: catches a pixel-centre convention mismatch between project_points and the renderer.
CENTROID_TOL_PX = 0.5


def _box(size_m=0.1):
    return trimesh.creation.box(extents=(size_m, size_m, size_m))


def _floor():
    floor = trimesh.creation.box(extents=(4.0, 4.0, 0.02))
    floor.apply_translation((0.0, 0.0, -0.01))
    return floor


def _static_trajectory(positions, rotations=None):
    """A single simulation sample at t=0: positions (n_objects, 3), rotations (n_objects, 3, 3)."""
    positions = np.asarray(positions, dtype=float)
    if rotations is None:
        rotations = np.broadcast_to(np.eye(3), (len(positions), 3, 3))
    return dict(times_s=np.array([0.0]), positions_m=positions[None], rotations=np.asarray(rotations)[None])


def _rot_z(angle_rad):
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _centroid_xy(mask):
    rows, cols = np.nonzero(mask)
    assert rows.size > 0, "empty silhouette"
    return np.array([cols.mean(), rows.mean()])


# --------------------------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("resolution", [(64, 64), (48, 80)])
def test_silhouette_centroid_follows_projected_position(resolution):
    # two simulation samples; at 1 fps frame 0 shows t=0 and frame 1 shows t=1 (the second pose)
    start, end = np.array([0.3, 0.2, 0.1]), np.array([-0.3, -0.35, 0.45])
    frames = render_frames(objects=[RenderObject(_box(), "steel")], static_meshes=[_floor()],
                           times_s=np.array([0.0, 1.0]), positions_m=np.stack([start, end])[:, None, :],
                           rotations=np.stack([np.eye(3), _rot_z(0.7)])[:, None], duration_s=2.0, fps=1.0,
                           resolution=resolution, appearance="silhouette", **CAMERA)
    assert frames.shape == (2, *resolution, 3)
    for frame, position in zip(frames, (start, end)):
        expected = project_points(position, resolution=resolution, **CAMERA)[0]
        np.testing.assert_allclose(_centroid_xy(frame[:, :, 0] == 255), expected, atol=CENTROID_TOL_PX,
                                   err_msg=f"position={position}, resolution={resolution}")
    assert not np.allclose(_centroid_xy(frames[0, :, :, 0]), _centroid_xy(frames[1, :, :, 0]), atol=5)


def test_one_renderer_per_process_and_size(monkeypatch):
    render.gl_platform()  # PYOPENGL_PLATFORM must be set before pyrender is imported
    import pyrender

    render_frames(**_good_args(duration_s=0.2, appearance="textureless"))  # this size's renderer exists from here on
    key = (os.getpid(), 16, 16)
    cached = gl._RENDERERS[key]
    made, deleted = [], []
    original = pyrender.OffscreenRenderer

    class Counting(original):
        def __init__(self, *args, **kwargs):
            made.append((kwargs["viewport_height"], kwargs["viewport_width"]))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(pyrender, "OffscreenRenderer", Counting)
    monkeypatch.setattr(original, "delete", lambda self: deleted.append(self))
    for appearance in render.APPEARANCES:  # reused, whatever the scene
        frames = render_frames(**_good_args(duration_s=0.2, appearance=appearance))
        assert frames.shape[0] == 6
    assert made == [] and gl._RENDERERS[key] is cached
    size = next((14, w) for w in range(18, 64, 2) if (os.getpid(), 14, w) not in gl._RENDERERS)
    for appearance in render.APPEARANCES:  # another size: one more renderer, kept as well
        render_frames(**_good_args(resolution=size, appearance=appearance))
    assert made == [size] and gl._RENDERERS[key] is cached
    assert isinstance(gl._RENDERERS[(os.getpid(), *size)], Counting)
    assert deleted == []  # never deleted before exit (OffscreenRenderer.delete would end every EGL context)


def test_project_points_conventions():
    res = (48, 80)
    centre = project_points(CAMERA["camera_look_at_m"], resolution=res, **CAMERA)[0]
    np.testing.assert_allclose(centre, [(80 - 1) / 2, (48 - 1) / 2], atol=1e-9)
    # +z world (up) goes up in the image (smaller y); behind the camera is NaN
    eye, target = np.array(CAMERA["camera_position_m"]), np.array(CAMERA["camera_look_at_m"])
    up = project_points(target + [0, 0, 0.1], resolution=res, **CAMERA)[0]
    assert up[1] < centre[1]
    behind = project_points(eye + (eye - target), resolution=res, **CAMERA)
    assert np.all(np.isnan(behind))
    # a point at the top edge of the vertical field of view lands on the top image border (y = -0.5)
    pose = render.camera_pose(camera_position_m=eye, camera_look_at_m=target)
    forward, cam_up = -pose[:3, 2], pose[:3, 1]
    edge = eye + forward + np.tan(np.radians(CAMERA["fov_deg"] / 2)) * cam_up
    np.testing.assert_allclose(project_points(edge, resolution=res, **CAMERA)[0], [39.5, -0.5], atol=1e-9)


def test_straight_down_camera():
    frames = render_frames(objects=[RenderObject(_box(), "wood")], static_meshes=[], resolution=(32, 32),
                           camera_position_m=(0.0, 0.0, 2.0), camera_look_at_m=(0.0, 0.0, 0.0), fov_deg=30.0,
                           duration_s=1 / 30, appearance="silhouette", **_static_trajectory([[0.1, 0.0, 0.0]]))
    expected = project_points([0.1, 0.0, 0.0], camera_position_m=(0, 0, 2.0), camera_look_at_m=(0, 0, 0),
                              fov_deg=30.0, resolution=(32, 32))[0]
    np.testing.assert_allclose(_centroid_xy(frames[0, :, :, 0]), expected, atol=CENTROID_TOL_PX)


# --------------------------------------------------------------------------------------------- timing


def test_frames_sample_poses_at_k_over_fps():
    times = np.array([0.0, 0.5, 1.0])
    positions = np.array([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [[1.0, 2.0, 0.0]]])
    rotations = np.stack([np.eye(3), _rot_z(np.pi / 2), _rot_z(np.pi / 2)])[:, None]
    query = render.frame_times_s(duration_s=2.0, fps=4.0)
    np.testing.assert_allclose(query, np.arange(8) / 4.0)
    pos, rot = render.interpolate_poses(times_s=times, positions_m=positions, rotations=rotations,
                                        query_times_s=query)
    np.testing.assert_allclose(pos[:, 0], [[0, 0, 0], [0.5, 0, 0], [1, 0, 0], [1, 1, 0]] + [[1, 2, 0]] * 4,
                               atol=1e-12)
    np.testing.assert_allclose(rot[1, 0], _rot_z(np.pi / 4), atol=1e-12)  # slerp halfway
    np.testing.assert_array_equal(rot[2, 0], rotations[1, 0])  # on a sample: the recorded matrix
    np.testing.assert_array_equal(rot[-1, 0], rotations[-1, 0])  # held after the simulation stopped
    assert render.frame_times_s(duration_s=1.5, fps=30.0).size == 45


def test_slerp_matches_random_rotations(rng):
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0, np.pi * 0.99, size=20)
    rotations = np.stack([trimesh.transformations.rotation_matrix(a, v)[:3, :3] for a, v in zip(angles, axes)])
    start = np.broadcast_to(np.eye(3), rotations.shape)
    _, halfway = render.interpolate_poses(times_s=[0.0, 1.0], positions_m=np.zeros((2, 20, 3)),
                                          rotations=np.stack([start, rotations]), query_times_s=[0.5])
    expected = np.stack([trimesh.transformations.rotation_matrix(a / 2, v)[:3, :3] for a, v in zip(angles, axes)])
    np.testing.assert_allclose(halfway[0], expected, atol=1e-9)


# --------------------------------------------------------------------------------------------- appearances


def _two_object_scene(materials, appearance, resolution=(64, 64)):
    objects = [RenderObject(_box(0.15), materials[0]),
               RenderObject(trimesh.creation.icosphere(subdivisions=2, radius=0.08), materials[1])]
    return render_frames(objects=objects, static_meshes=[_floor()], resolution=resolution, duration_s=1 / 30,
                         appearance=appearance, **CAMERA,
                         **_static_trajectory([[0.0, 0.0, 0.075], [0.2, 0.25, 0.08]],
                                              rotations=np.stack([_rot_z(0.4), np.eye(3)])))


def test_textureless_ignores_material_and_textured_does_not():
    plain_a = _two_object_scene(("steel", "wood"), "textureless")
    plain_b = _two_object_scene(("wood", "glass"), "textureless")
    np.testing.assert_array_equal(plain_a, plain_b)
    textured_a = _two_object_scene(("steel", "wood"), "textured")
    textured_b = _two_object_scene(("wood", "glass"), "textured")
    assert textured_a.shape == plain_a.shape == (1, 64, 64, 3) and textured_a.dtype == np.uint8
    assert np.abs(textured_a.astype(int) - textured_b.astype(int)).max() > 40
    assert not np.array_equal(textured_a, plain_a)


def test_silhouettes_are_binary_and_grey():
    frames = _two_object_scene(("marble", "aluminum"), "silhouette")
    assert set(np.unique(frames)) == {0, 255}
    np.testing.assert_array_equal(frames[..., 0], frames[..., 1])
    np.testing.assert_array_equal(frames[..., 0], frames[..., 2])
    # the floor covers the lower half of the view but is not part of the mask
    shaded = _two_object_scene(("marble", "aluminum"), "textureless")
    assert shaded[0, -1].min() > 0 and frames[0, -1].max() == 0


def test_scenery_in_front_hides_the_mask():
    wall = trimesh.creation.box(extents=(0.02, 0.6, 0.6))
    wall.apply_translation((0.5, -0.25, 0.3))  # between the camera and the object
    kwargs = dict(objects=[RenderObject(_box(0.2), "oak")], resolution=(48, 48), duration_s=1 / 30,
                  appearance="silhouette", **CAMERA, **_static_trajectory([[0.0, 0.0, 0.1]]))
    open_view = render_frames(static_meshes=[], **kwargs)
    hidden = render_frames(static_meshes=[wall], **kwargs)
    assert (hidden == 255).sum() < 0.5 * (open_view == 255).sum()


def test_default_resolution_is_224():
    frames = render_frames(objects=[RenderObject(_box(), "ceramic")], static_meshes=[_floor()],
                           duration_s=0.1, **CAMERA, **_static_trajectory([[0.0, 0.0, 0.05]]))
    assert frames.shape == (3, 224, 224, 3) and frames.dtype == np.uint8


def test_every_material_has_an_appearance():
    from synth.materials import material_names

    assert set(material_names()) <= set(render.MATERIAL_APPEARANCE)
    for name, look in render.MATERIAL_APPEARANCE.items():
        assert 0 <= look.roughness <= 1 and 0 <= look.metallic <= 1, name
        image = render._texture_image(name)
        assert image.shape == (render.TEXTURE_SIZE_PX, render.TEXTURE_SIZE_PX, 3) and image.dtype == np.uint8
        np.testing.assert_array_equal(image, render._texture_image(name))  # deterministic
    assert render.MATERIAL_APPEARANCE["steel"].metallic == 1.0
    assert render.MATERIAL_APPEARANCE["aluminum"].metallic == 1.0


# --------------------------------------------------------------------------------------------- argument errors


def _good_args(**changes):
    args = dict(objects=[RenderObject(_box(), "steel")], static_meshes=[], duration_s=0.1, resolution=(16, 16),
                **CAMERA, **_static_trajectory([[0.0, 0.0, 0.0]]))
    args.update(changes)
    return args


@pytest.mark.parametrize("changes, message", [
    (dict(appearance="wireframe"), "'appearance' must be one of"),
    (dict(positions_m=np.zeros((1, 2, 3))), r"'positions_m' must have shape \(n_steps, n_objects, 3\)"),
    (dict(positions_m=np.full((1, 1, 3), np.nan)), "'positions_m' contains NaN"),
    (dict(rotations=np.full((1, 1, 3, 3), 2.0)), "'rotations' must be proper rotation matrices"),
    (dict(times_s=np.array([0.0, 0.0]), positions_m=np.zeros((2, 1, 3)),
          rotations=np.broadcast_to(np.eye(3), (2, 1, 3, 3))), "'times_s' must be strictly increasing"),
    (dict(fov_deg=180.0), r"'fov_deg' must be in \(0, 180\)"),
    (dict(duration_s=-1.0), "'duration_s' must be > 0"),
    (dict(duration_s=0.001), "gives no frame"),
    (dict(fps=0.0), "'fps' must be > 0"),
    (dict(resolution=(16,)), "'resolution' must be"),
    (dict(camera_look_at_m=CAMERA["camera_position_m"]), "'camera_look_at_m' must differ"),
    (dict(camera_position_m=(0.0, np.inf, 0.0)), "'camera_position_m' must be a finite 3-vector"),
    (dict(static_meshes=["floor"]), r"'static_meshes\[0\]' must be a trimesh.Trimesh"),
    (dict(platform="vulkan"), "'platform' must be one of"),
])
def test_render_rejects_bad_arguments(changes, message):
    with pytest.raises(RenderError, match=message):
        render_frames(**_good_args(**changes))


def test_render_object_checks():
    with pytest.raises(RenderError, match="'material' of RenderObject must be one of"):
        RenderObject(_box(), "unobtanium")
    with pytest.raises(RenderError, match="'mesh' of RenderObject must be a trimesh.Trimesh"):
        RenderObject(np.zeros((3, 3)), "steel")


def test_platform_environment_variable_is_checked(monkeypatch):
    monkeypatch.setenv("AUDIBLE_SHAPES_GL", "vulkan")
    with pytest.raises(RenderError, match="'AUDIBLE_SHAPES_GL' must be one of"):
        render.gl_platform()


def test_platform_is_fixed_once_opengl_is_imported():
    render_frames(**_good_args(appearance="silhouette"))  # imports pyrender and OpenGL
    active = render.gl_platform()
    other = next(p for p in render.GL_PLATFORMS if p != active)
    if gl._platform_state.get("fallback_from") == other:
        pytest.skip("EGL fell back to OSMesa in this process; asking for 'egl' again is silent by design")
    with pytest.warns(render.RenderPlatformWarning, match="fixed once OpenGL is imported"):
        assert render.gl_platform(other) == active
    assert os.environ["PYOPENGL_PLATFORM"] == active


# --------------------------------------------------------------------------------------------- subprocesses

_SUBPROCESS_RENDER = textwrap.dedent("""
    import json, sys, warnings
    import numpy as np, trimesh
    import synth.image.render as render
    before = sorted(m for m in ("pyrender", "OpenGL", "torch") if m in sys.modules)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = render.render_frames(
            objects=[render.RenderObject(trimesh.creation.box(extents=(0.1, 0.1, 0.1)), "steel")],
            static_meshes=[], times_s=np.array([0.0]), positions_m=np.array([[[0.3, 0.2, 0.1]]]),
            rotations=np.eye(3)[None, None], camera_position_m=(2.0, -1.0, 1.0),
            camera_look_at_m=(0.0, 0.0, 0.2), fov_deg=35.0, duration_s=1 / 30, resolution=(48, 48),
            appearance="silhouette")
    import OpenGL.platform
    rows, cols = np.nonzero(frames[0, :, :, 0])
    print(json.dumps(dict(before=before, platform=render.gl_platform(),
                          pyopengl=type(OpenGL.platform.PLATFORM).__name__,
                          centroid=[float(cols.mean()), float(rows.mean())],
                          warnings=[str(w.message) for w in caught])))
""")


def _render_in_subprocess(**env_changes):
    env = dict(os.environ, **env_changes)
    env.pop("PYOPENGL_PLATFORM", None)
    done = subprocess.run([sys.executable, "-c", _SUBPROCESS_RENDER], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_import_is_cheap_and_osmesa_renders():
    result = _render_in_subprocess(AUDIBLE_SHAPES_GL="osmesa")
    assert result["before"] == []  # importing synth.image.render touched neither OpenGL nor torch
    assert result["platform"] == "osmesa" and result["pyopengl"] == "OSMesaPlatform"
    assert result["warnings"] == []
    expected = project_points([0.3, 0.2, 0.1], resolution=(48, 48), **CAMERA)[0]
    np.testing.assert_allclose(result["centroid"], expected, atol=CENTROID_TOL_PX)


def test_egl_failure_falls_back_to_osmesa():
    # no EGL device 99: the EGL probe fails and rendering continues on OSMesa, with a warning
    result = _render_in_subprocess(EGL_DEVICE_ID="99", AUDIBLE_SHAPES_GL="egl")
    assert result["platform"] == "osmesa" and result["pyopengl"] == "OSMesaPlatform"
    assert any("falling back to OSMesa" in w for w in result["warnings"]), result["warnings"]


# --------------------------------------------------------------------------------------------- video


def _decode(path):
    import av

    with av.open(str(path)) as container:
        video = container.streams.video[0]
        codec, pix_fmt = video.codec_context.name, video.codec_context.pix_fmt
        audio_streams = len(container.streams.audio)
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    n_samples, rate = 0, None
    if audio_streams:
        with av.open(str(path)) as container:
            stream = container.streams.audio[0]
            rate = stream.codec_context.sample_rate
            assert stream.codec_context.name == "aac"
            n_samples = sum(f.samples for f in container.decode(audio=0))
    return dict(codec=codec, pix_fmt=pix_fmt, frames=np.stack(frames), n_samples=n_samples, rate=rate)


def test_write_video_round_trip(tmp_path, rng):
    sample_rate_hz, n_frames = 44100, 12
    frames = np.zeros((n_frames, 64, 48, 3), dtype=np.uint8)
    for k in range(n_frames):  # a moving bright square on a coloured background, so H.264 has content
        frames[k, :, :] = (40, 90, 160)
        frames[k, 10 + 2 * k:26 + 2 * k, 8:24] = 230
    t = np.arange(int(1.5 * sample_rate_hz)) / sample_rate_hz
    audio = (0.5 * np.sin(2 * np.pi * 440.0 * t) * np.exp(-3 * t)).astype(np.float32)
    out = write_video(tmp_path / "clips" / "scene.mp4", frames, fps=30.0, audio=audio,
                      sample_rate_hz=sample_rate_hz)
    assert out == tmp_path / "clips" / "scene.mp4"
    assert sorted(p.name for p in out.parent.iterdir()) == ["scene.mp4"]  # no temporary left
    decoded = _decode(out)
    assert decoded["codec"] == "h264" and decoded["pix_fmt"] == "yuv420p"
    assert decoded["frames"].shape == frames.shape
    assert np.abs(decoded["frames"].astype(int) - frames.astype(int)).mean() < 6  # crf 18 is near lossless
    assert decoded["rate"] == sample_rate_hz
    aac_frame_s = 1024 / sample_rate_hz  # ~23 ms
    assert abs(decoded["n_samples"] / sample_rate_hz - 1.5) <= aac_frame_s


def test_write_video_of_rendered_frames_without_audio(tmp_path):
    frames = _two_object_scene(("oak", "steel"), "textured", resolution=(64, 64))
    frames = np.repeat(frames, 3, axis=0)
    decoded = _decode(write_video(tmp_path / "silent.mp4", frames, fps=30.0))
    assert decoded["frames"].shape == (3, 64, 64, 3) and decoded["n_samples"] == 0


_GOOD_FRAMES = np.zeros((4, 16, 16, 3), dtype=np.uint8)
_GOOD_AUDIO = np.zeros(4410, dtype=np.float32)


@pytest.mark.parametrize("kwargs, message", [
    (dict(frames=np.zeros((4, 16, 16), dtype=np.uint8)), r"'frames' must have shape \(n_frames, height, width, 3\)"),
    (dict(frames=np.zeros((4, 16, 16, 4), dtype=np.uint8)), r"'frames' must have shape"),
    (dict(frames=np.zeros((0, 16, 16, 3), dtype=np.uint8)), "n_frames >= 1"),
    (dict(frames=np.zeros((4, 16, 16, 3), dtype=np.float32)), "'frames' must be uint8; got float32"),
    (dict(frames=np.zeros((4, 15, 16, 3), dtype=np.uint8)), "must be even"),
    (dict(fps=-30.0), "'fps' must be > 0"),
    (dict(audio=np.array([0.0, np.nan, 0.0], dtype=np.float32)), "'audio' contains NaN"),
    (dict(audio=np.full(100, 1.5, dtype=np.float32)), r"'audio' must lie in \[-1, 1\]"),
    (dict(audio=np.zeros((2, 100), dtype=np.float32)), "'audio' must be mono"),
    (dict(audio=np.zeros(100, dtype=np.int16)), "'audio' must be floating point"),
    (dict(sample_rate_hz=None), "'sample_rate_hz' must be one of"),
    (dict(sample_rate_hz=12345), "'sample_rate_hz' must be one of"),
    (dict(audio=None), "'sample_rate_hz' given without 'audio'"),
])
def test_write_video_rejects_bad_input_and_writes_nothing(tmp_path, kwargs, message):
    args = dict(frames=_GOOD_FRAMES, fps=30.0, audio=_GOOD_AUDIO, sample_rate_hz=44100)
    args.update(kwargs)
    with pytest.raises(RenderError, match=message):
        write_video(tmp_path / "out" / "bad.mp4", args.pop("frames"), **args)
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_torchvision_imports_after_rendering():
    """Regression: loading triton (via torchvision -> torch._dynamo) after llvmpipe made a context segfaulted."""
    code = _SUBPROCESS_RENDER + "\nimport torchvision\nprint('imported torchvision')\n"
    env = dict(os.environ)
    env.pop("PYOPENGL_PLATFORM", None)
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-3000:]}"
    assert done.stdout.strip().splitlines()[-1] == "imported torchvision"
