"""Silhouettes by background subtraction (recordings/silhouettes.py), one-channel images, the renderer's
stand-in options (backdrop, moving camera, light) and the `background` manifest column.

The frames are made here: a textured, noisy background and a dark disc that moves across it, so the true mask
of every frame is known."""

from __future__ import annotations

import numpy as np
import pytest

from av_models.data import DataError, prepare_image
from recordings.realdata import ManifestError, load_manifest
from recordings.silhouettes import SilhouetteOptions, extract_silhouettes, largest_component

H, W, N = 48, 64, 12


def _scene(rng, *, with_object=True):
    yy, xx = np.mgrid[:H, :W]
    wall = 110 + 40 * np.sin(xx / 5.0)[..., None] * np.array([1.0, 0.8, 0.6]) + 10 * np.cos(yy / 3.0)[..., None]
    frames, masks = [], []
    for k in range(N):
        cx, cy = 10 + 3.5 * k, 24
        mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= 6.0 ** 2
        image = wall.copy()
        if with_object:
            image[mask] = (40, 60, 200)
        frames.append(np.clip(image + rng.normal(0, 3, image.shape), 0, 255).astype(np.uint8))
        masks.append(mask & with_object)
    return np.stack(frames), np.stack(masks)


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


@pytest.mark.parametrize("method", ["mog2", "knn"])
def test_a_clean_plate_gives_the_object_mask(method):
    rng = np.random.default_rng(0)
    frames, truth = _scene(rng)
    plate, _ = _scene(rng, with_object=False)
    masks = extract_silhouettes(frames, background=plate[:3], options=SilhouetteOptions(method=method))
    assert masks.shape == frames.shape and masks.dtype == np.uint8
    assert set(np.unique(masks)) <= {0, 255}
    assert np.array_equal(masks[..., 0], masks[..., 1]) and np.array_equal(masks[..., 0], masks[..., 2])
    ious = [_iou(masks[k, :, :, 0] > 0, truth[k]) for k in range(N)]
    assert min(ious) > 0.8, ious


def test_without_a_plate_a_moving_object_is_found_once_the_model_has_learned():
    rng = np.random.default_rng(1)
    frames, truth = _scene(rng)
    masks = extract_silhouettes(frames)
    # the first frame is all background to a model that has seen nothing else; later the disc has moved on
    assert _iou(masks[-1, :, :, 0] > 0, truth[-1]) > 0.6


def test_a_plate_of_the_empty_scene_gives_empty_masks_and_output_size_scales():
    rng = np.random.default_rng(2)
    plate, _ = _scene(rng, with_object=False)
    empty, _ = _scene(rng, with_object=False)
    assert not extract_silhouettes(empty, background=plate).any()
    frames, truth = _scene(rng)
    small = extract_silhouettes(frames, background=plate, output_size=(32, 24))
    assert small.shape == (N, 24, 32, 3)
    assert abs((small[..., 0] > 0).mean() - truth.mean()) < 0.02


def test_largest_component_and_bad_input():
    mask = np.zeros((10, 10), bool)
    mask[1:3, 1:3] = True
    mask[5:9, 5:9] = True
    kept = largest_component(mask)
    assert kept.sum() == 16 and kept[6, 6] and not kept[1, 1]
    assert not largest_component(np.zeros((4, 4), bool)).any()
    rng = np.random.default_rng(3)
    frames, _ = _scene(rng)
    with pytest.raises(ValueError, match="uint8 RGB frames"):
        extract_silhouettes(frames.astype(np.float32))
    with pytest.raises(ValueError, match="same size"):
        extract_silhouettes(frames, background=frames[:1, :20])
    with pytest.raises(ValueError, match="method"):
        SilhouetteOptions(method="median")
    with pytest.raises(ValueError, match="history"):
        SilhouetteOptions(history=0)


def test_one_channel_images():
    frames = np.zeros((3, 8, 8, 3), np.uint8)
    frames[1, 2:4, 2:4] = 255
    image = prepare_image(frames, channels=1)
    assert image.shape == (1, 8, 8) and float(image.sum()) == 4.0
    assert prepare_image(frames, channels=3).shape == (3, 8, 8)
    with pytest.raises(DataError, match="channels"):
        prepare_image(frames, channels=2)


def test_the_background_column(tmp_path):
    import soundfile

    soundfile.write(tmp_path / "a.wav", np.zeros(100, np.float32), 22050)
    (tmp_path / "plate.png").write_bytes(b"")
    (tmp_path / "m.csv").write_text("path,label,background\na.wav,metal,plate.png\n")
    clip, = load_manifest(tmp_path / "m.csv")
    assert clip.extra["background"] == str((tmp_path / "plate.png").resolve())
    (tmp_path / "m.csv").write_text("path,label,background\na.wav,metal,plate.gif\n")
    with pytest.raises(ManifestError, match="unsupported format"):
        load_manifest(tmp_path / "m.csv")
    (tmp_path / "m.csv").write_text("path,label,background\na.wav,metal,missing.png\n")
    with pytest.raises(ManifestError, match="not found"):
        load_manifest(tmp_path / "m.csv")


def _box_scene():
    import trimesh

    from synth.image.render import RenderObject

    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    times = np.array([0.0, 1.0])
    kwargs = dict(objects=[RenderObject(box, "steel")], static_meshes=[], times_s=times,
                  positions_m=np.zeros((2, 1, 3)), rotations=np.tile(np.eye(3), (2, 1, 1, 1)),
                  camera_position_m=(1.5, 0.0, 0.5), camera_look_at_m=(0.0, 0.0, 0.0), fov_deg=40.0,
                  duration_s=2 / 30, fps=30.0, resolution=(32, 32), appearance="textured")
    return kwargs


def test_render_options_for_stand_ins():
    from synth.errors import RenderError
    from synth.image.render import render_frames

    kwargs = _box_scene()
    plain = render_frames(**kwargs)
    backdrop = np.zeros((32, 32, 3), np.uint8)
    backdrop[..., 1] = 200
    walled = render_frames(**kwargs, backdrop=backdrop)
    empty = (walled == backdrop).all(axis=-1)
    assert 0.3 < empty.mean() < 0.99  # the box covers the middle, the backdrop the rest
    assert np.array_equal(walled[~empty], plain[~empty])
    dim = render_frames(**kwargs, key_light_scale=0.3)
    warm = render_frames(**kwargs, light_color_srgb=(1.0, 0.5, 0.2))
    box = ~empty[0]
    assert dim[0][box].mean() < plain[0][box].mean()
    assert warm[0][box][:, 2].mean() < plain[0][box][:, 2].mean()
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.0]])
    moved = render_frames(**kwargs, camera_offsets_m=offsets)
    assert np.array_equal(moved[0], plain[0]) and not np.array_equal(moved[1], plain[1])
    with pytest.raises(RenderError, match="camera_offsets_m"):
        render_frames(**kwargs, camera_offsets_m=np.zeros((5, 3)))
    with pytest.raises(RenderError, match="backdrop"):
        render_frames(**kwargs, backdrop=np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(RenderError, match="light_color_srgb"):
        render_frames(**kwargs, light_color_srgb=(2.0, 0.0, 0.0))
    with pytest.raises(RenderError, match="silhouettes"):
        render_frames(**{**kwargs, "appearance": "silhouette"}, backdrop=backdrop)
