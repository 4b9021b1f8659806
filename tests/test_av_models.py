"""Tests of av_models: SoundNet-8, the ResNet-18 visual stream, the two-stream net,
masked losses, checkpoints and feature extraction.

Expected layer sizes come from the SoundNet-8 table in shared/reference/anchors.md
(copied below, independently of av_models' own constants) and the conv/pool length
formulas. Everything runs on the CPU with batches of 1-2 and 64x64 images.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F
from torchvision.models import ResNet18_Weights, resnet18

from conftest import eps_atol

import av_models
from av_models import (
    CheckpointError,
    SoundNet8,
    SoundNet8_Weights,
    TwoStreamNet,
    VisualStream,
    extract_features,
    get_model,
    list_models,
    load_checkpoint,
    masked_attribute_accuracy,
    masked_attribute_loss,
    masked_material_accuracy,
    masked_material_loss,
    resnet18_visual,
    save_checkpoint,
    soundnet8,
    two_stream_net,
)
from av_models.soundnet import SOUNDNET8_MIN_SAMPLES, SOUNDNET8_MIN_SAMPLES_CONV8

SAMPLE_RATE_HZ = 22_050

# anchors.md, "SoundNet-8 (Aytar, Vondrick, Torralba 2016; the original Torch7 definition)":
# name, in, out, kernel, stride, padding, max-pool size (0: none; stride = size).
ANCHORS_SOUNDNET8 = [
    ("conv1", 1, 16, 64, 2, 32, 8),
    ("conv2", 16, 32, 32, 2, 16, 8),
    ("conv3", 32, 64, 16, 2, 8, 0),
    ("conv4", 64, 128, 8, 2, 4, 0),
    ("conv5", 128, 256, 4, 2, 2, 4),
    ("conv6", 256, 512, 4, 2, 2, 0),
    ("conv7", 512, 1024, 4, 2, 2, 0),
]
ANCHORS_CONV8 = [("conv8_objects", 1024, 1000, 8, 2, 0), ("conv8_scenes", 1024, 401, 8, 2, 0)]


def float32_atol(factor: float) -> float:
    """``factor * eps(float32)``; each use says why its factor is what it is."""
    return eps_atol(np.float32, factor)


def expected_lengths(n_samples: int) -> dict[str, int]:
    """Time lengths from the anchors table: conv floor((L + 2p - k) / s) + 1, max-pool floor(L / size)."""
    lengths = {}
    length = n_samples
    for name, _, _, kernel, stride, padding, pool in ANCHORS_SOUNDNET8:
        length = (length + 2 * padding - kernel) // stride + 1
        lengths[name] = length
        if pool:
            length = length // pool
            lengths["pool" + name[4:]] = length
    for name, _, _, kernel, stride, padding in ANCHORS_CONV8:
        lengths[name] = max((length + 2 * padding - kernel) // stride + 1, 0)
    return lengths


def audio(batch: int, seconds: float, *, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, int(round(seconds * SAMPLE_RATE_HZ)), generator=generator) * 2 - 1


def images(*shape: int, seed: int = 1) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def soundnet_eval() -> SoundNet8:
    torch.manual_seed(0)
    return SoundNet8().eval()


@pytest.fixture(scope="module")
def soundnet_no_conv8_eval() -> SoundNet8:
    torch.manual_seed(0)
    return SoundNet8(include_conv8=False).eval()


# --------------------------------------------------------------------------- SoundNet-8 structure


def test_conv_layers_match_anchors_table(soundnet_eval):
    for name, c_in, c_out, kernel, stride, padding, pool in ANCHORS_SOUNDNET8:
        block = getattr(soundnet_eval, name)
        conv = block.conv
        assert isinstance(conv, nn.Conv1d), name
        assert (conv.in_channels, conv.out_channels) == (c_in, c_out), name
        assert (conv.kernel_size, conv.stride, conv.padding) == ((kernel,), (stride,), (padding,)), name
        assert conv.bias is not None, name
        assert isinstance(block.bn, nn.BatchNorm1d) and block.bn.num_features == c_out, name
        if pool:
            assert isinstance(block.pool, nn.MaxPool1d), name
            assert (block.pool.kernel_size, block.pool.stride, block.pool.ceil_mode) == (pool, pool, False), name
        else:
            assert block.pool is None, name
    for name, c_in, c_out, kernel, stride, padding in ANCHORS_CONV8:
        head = getattr(soundnet_eval, name)
        conv = head.conv
        assert (conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding) == (
            c_in, c_out, (kernel,), (stride,), (padding,)
        ), name
        assert head.bn is None and head.pool is None, name


def anchors_parameter_count(*, include_conv8: bool) -> int:
    """Conv weights + biases, plus BN weight + bias (running stats are buffers), from the table."""
    total = sum(c_out * c_in * k + c_out + 2 * c_out for _, c_in, c_out, k, _, _, _ in ANCHORS_SOUNDNET8)
    if include_conv8:
        total += sum(c_out * c_in * k + c_out for _, c_in, c_out, k, _, _ in ANCHORS_CONV8)
    return total


@pytest.mark.parametrize("include_conv8", [True, False])
def test_parameter_count_matches_anchors_table(include_conv8, soundnet_eval, soundnet_no_conv8_eval):
    model = soundnet_eval if include_conv8 else soundnet_no_conv8_eval
    counted = sum(p.numel() for p in model.parameters())
    assert counted == anchors_parameter_count(include_conv8=include_conv8)
    key = "num_params" if include_conv8 else "num_params_without_conv8"
    assert SoundNet8_Weights.AYTAR2016_FLICKR.meta[key] == counted


@pytest.mark.parametrize("seconds", [1.0, 2.0, 5.0])
def test_every_layer_output_shape(seconds, soundnet_eval):
    n_samples = int(seconds * SAMPLE_RATE_HZ)
    expected = expected_lengths(n_samples)
    layers = [name for name in soundnet_eval.layer_names if not name.startswith("conv8")]
    with torch.no_grad():
        outputs = soundnet_eval.features(audio(1, seconds), layers=layers)
    assert list(outputs) == layers
    channels = {name: c_out for name, _, c_out, *_ in ANCHORS_SOUNDNET8}
    for name, value in outputs.items():
        c = channels["conv" + name[4:]] if name.startswith("pool") else channels[name]
        assert tuple(value.shape) == (1, c, expected[name]), f"{name} at {seconds} s"
        assert expected[name] >= 1
    with torch.no_grad():
        embedding = soundnet_eval(audio(1, seconds))
    assert tuple(embedding.shape) == (1, 1024)
    assert av_models.soundnet.soundnet8_output_lengths(n_samples) == expected


def test_embedding_is_conv7_max_over_time(soundnet_eval):
    x = audio(2, 1.0)
    with torch.no_grad():
        conv7 = soundnet_eval.features(x, layers=["conv7"])["conv7"]
        torch.testing.assert_close(soundnet_eval(x), conv7.amax(dim=-1), rtol=0, atol=0)
    mean_model = SoundNet8(temporal_pooling="mean", include_conv8=False).eval()
    mean_model.load_state_dict(soundnet_no_conv8_state(soundnet_eval))
    with torch.no_grad():
        torch.testing.assert_close(mean_model(x), conv7.mean(dim=-1), rtol=0, atol=0)


def soundnet_no_conv8_state(model: SoundNet8) -> dict[str, torch.Tensor]:
    return {k: v for k, v in model.state_dict().items() if not k.startswith("conv8")}


def test_conv8_heads_need_the_minimum_length(soundnet_eval):
    n_min = SOUNDNET8_MIN_SAMPLES_CONV8
    expected = expected_lengths(n_min)
    assert expected["conv8_objects"] == 1 and expected_lengths(n_min - 1)["conv8_objects"] == 0
    assert 9.4 < n_min / SAMPLE_RATE_HZ < 9.6  # anchors.md: "conv8 needs roughly 9.5 s"
    with torch.no_grad():
        objects, scenes = soundnet_eval.conv8_logits(torch.zeros(1, n_min))
    assert tuple(objects.shape) == (1, 1000, 1) and tuple(scenes.shape) == (1, 401, 1)
    with pytest.raises(ValueError, match=f"at least {n_min} samples"):
        soundnet_eval.conv8_logits(torch.zeros(1, n_min - 1))
    with pytest.raises(NotImplementedError, match="include_conv8=False"):
        SoundNet8(include_conv8=False).conv8_logits(torch.zeros(1, n_min))


# --------------------------------------------------------------------------- input scaling


def test_default_input_scale_is_256_and_documented():
    assert SoundNet8().input_scale == 256.0
    assert SoundNet8_Weights.AYTAR2016_FLICKR.meta["input_scale"] == 256.0
    assert SoundNet8_Weights.AYTAR2016_FLICKR.meta["sample_rate_hz"] == SAMPLE_RATE_HZ
    assert SoundNet8_Weights.AYTAR2016_FLICKR.meta["embedding_dim"] == 1024


@pytest.mark.parametrize("scale", [256.0, 3.7])
def test_scale_s_on_x_equals_scale_1_on_s_times_x(scale, soundnet_no_conv8_eval):
    scaled = SoundNet8(input_scale=scale, include_conv8=False).eval()
    unscaled = SoundNet8(input_scale=1.0, include_conv8=False).eval()
    state = soundnet_no_conv8_eval.state_dict()
    scaled.load_state_dict(state)
    unscaled.load_state_dict(state)
    x = audio(2, 0.5)
    with torch.no_grad():
        # x * s and (s * x) * 1 are the same float32 products: exact equality.
        torch.testing.assert_close(scaled(x), unscaled(scale * x), rtol=0, atol=0)
        # ...and the scale matters (conv biases make the network non-homogeneous).
        assert not torch.allclose(scaled(x), unscaled(x))


@pytest.mark.parametrize("bad", [0.0, -256.0, float("nan"), float("inf"), True, "256"])
def test_bad_input_scale_is_rejected(bad):
    with pytest.raises(ValueError, match="input_scale"):
        SoundNet8(input_scale=bad)


# --------------------------------------------------------------------------- short clips and validation


def test_minimum_length_is_the_first_with_every_layer_nonempty():
    lengths_at_min = expected_lengths(SOUNDNET8_MIN_SAMPLES)
    lengths_below = expected_lengths(SOUNDNET8_MIN_SAMPLES - 1)
    up_to_conv7 = [name for name in lengths_at_min if not name.startswith("conv8")]
    assert all(lengths_at_min[name] >= 1 for name in up_to_conv7)
    assert any(lengths_below[name] == 0 for name in up_to_conv7)


def test_quarter_second_clip_works(soundnet_no_conv8_eval):
    x = audio(2, 0.25)  # 5,512 samples, above the 4,574 minimum: no padding needed
    with torch.no_grad():
        assert tuple(soundnet_no_conv8_eval(x).shape) == (2, 1024)
    model = SoundNet8(include_conv8=False).train()  # batch 2: BatchNorm has 2 values per channel
    model(x).sum().backward()
    assert model.conv1.conv.weight.grad.abs().sum() > 0


def test_very_short_clip_is_zero_padded_to_the_minimum(soundnet_no_conv8_eval):
    x = audio(2, 0.05)  # 1,102 samples: pool5 would be empty
    assert expected_lengths(x.shape[-1])["pool5"] == 0
    padded = F.pad(x, (0, SOUNDNET8_MIN_SAMPLES - x.shape[-1]))
    with torch.no_grad():
        torch.testing.assert_close(soundnet_no_conv8_eval(x), soundnet_no_conv8_eval(padded), rtol=0, atol=0)
        conv7 = soundnet_no_conv8_eval.features(x, layers="conv7")["conv7"]
    assert tuple(conv7.shape) == (2, 1024, 1)


def test_very_short_clip_raises_with_the_minimum_when_asked():
    model = SoundNet8(short_clip="raise", include_conv8=False).eval()
    with pytest.raises(ValueError, match=f"at least {SOUNDNET8_MIN_SAMPLES} samples"):
        model(torch.zeros(1, 100))
    with pytest.raises(ValueError, match="short_clip"):
        SoundNet8(short_clip="crop")


@pytest.mark.parametrize(
    "waveform, message",
    [
        (torch.zeros(1, 2, 22050), r"\(batch, samples\) or \(batch, 1, samples\).*\(1, 2, 22050\)"),
        (torch.zeros(22050), r"got shape \(22050,\)"),
        (torch.zeros(1, 0), "0 samples"),
        (torch.zeros(1, 22050, dtype=torch.int16), "floating-point"),
        (torch.full((1, 22050), float("nan")), "NaN"),
    ],
)
def test_bad_waveforms_are_rejected(waveform, message, soundnet_no_conv8_eval):
    with pytest.raises(ValueError, match=message):
        soundnet_no_conv8_eval(waveform)


def test_channel_dimension_is_optional(soundnet_no_conv8_eval):
    x = audio(1, 0.5)
    with torch.no_grad():
        torch.testing.assert_close(soundnet_no_conv8_eval(x), soundnet_no_conv8_eval(x[:, None]), rtol=0, atol=0)


def test_unknown_feature_layer_lists_known_layers(soundnet_no_conv8_eval):
    with pytest.raises(ValueError, match="conv9.*known layers: conv1, pool1"):
        soundnet_no_conv8_eval.features(audio(1, 0.5), layers=["conv9"])
    with pytest.raises(ValueError, match="conv8_objects"):  # not built, so unknown
        soundnet_no_conv8_eval.features(audio(1, 0.5), layers=["conv8_objects"])


# --------------------------------------------------------------------------- visual stream


@pytest.fixture(scope="module")
def visual_eval() -> VisualStream:
    torch.manual_seed(0)
    return VisualStream().eval()


def test_visual_stream_is_resnet18_without_fc(visual_eval):
    assert isinstance(visual_eval.backbone.fc, nn.Identity)
    reference = resnet18(weights=None)
    n_fc = sum(p.numel() for p in reference.fc.parameters())
    assert sum(p.numel() for p in visual_eval.parameters()) == sum(p.numel() for p in reference.parameters()) - n_fc
    with torch.no_grad():
        assert tuple(visual_eval(images(2, 3, 64, 64)).shape) == (2, 512)


def test_visual_stream_one_channel_silhouettes():
    torch.manual_seed(0)
    model = VisualStream(in_channels=1).eval()
    assert tuple(model.backbone.conv1.weight.shape) == (64, 1, 7, 7)
    with torch.no_grad():
        assert tuple(model(images(2, 1, 64, 64)).shape) == (2, 512)
    with pytest.raises(ValueError, match="3 channels.*in_channels=1"):
        model(images(2, 3, 64, 64))
    with pytest.raises(ValueError, match="in_channels"):
        VisualStream(in_channels=0)


@pytest.mark.parametrize("frame_pooling", ["mean", "max"])
def test_visual_stream_pools_k_frames(frame_pooling, visual_eval):
    model = VisualStream(frame_pooling=frame_pooling).eval()
    model.load_state_dict(visual_eval.state_dict())
    frames = images(2, 3, 3, 64, 64)  # (batch, K, C, H, W)
    with torch.no_grad():
        pooled = model(frames)
        per_frame = torch.stack([model(frames[:, k]) for k in range(frames.shape[1])], dim=1)
    expected = per_frame.mean(dim=1) if frame_pooling == "mean" else per_frame.amax(dim=1)
    assert tuple(pooled.shape) == (2, 512)
    # Same math at a different batch size; convolution kernels may sum in another order.
    torch.testing.assert_close(pooled, expected, rtol=float32_atol(1e3), atol=float32_atol(1e3))


def test_visual_stream_rejects_bad_shapes(visual_eval):
    with pytest.raises(ValueError, match=r"\(batch, 3, H, W\).*got shape \(3, 64, 64\)"):
        visual_eval(images(3, 64, 64))
    with pytest.raises(ValueError, match="frame_pooling"):
        VisualStream(frame_pooling="median")


# --------------------------------------------------------------------------- two-stream network


@pytest.mark.parametrize(
    "modality, fused_dim", [("audio", 1024), ("visual", 512), ("av", 1536)]
)
@pytest.mark.parametrize("task, n_outputs", [("material", 7), ("attributes", 9)])
def test_two_stream_output_shapes(modality, fused_dim, task, n_outputs):
    torch.manual_seed(0)
    kwargs = {"n_classes": 7} if task == "material" else {}
    net = TwoStreamNet(modality=modality, task=task, n_slots=3, **kwargs).eval()
    assert net.fused_dim == fused_dim
    assert (net.audio_stream is not None) == (modality != "visual")
    assert (net.visual_stream is not None) == (modality != "audio")
    with torch.no_grad():
        fused = net.embed(audio=audio(2, 0.5), image=images(2, 3, 64, 64))
        logits = net(audio=audio(2, 0.5), image=images(2, 3, 64, 64))
    assert tuple(fused.shape) == (2, fused_dim)
    assert tuple(logits.shape) == (2, 3, n_outputs)


def test_two_stream_audio_stream_has_no_conv8_heads():
    net = TwoStreamNet(modality="audio", n_classes=7)
    assert not any(name.startswith("audio_stream.conv8") for name in net.state_dict())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"modality": "audiovisual", "n_classes": 7}, r"'modality' must be one of \('audio', 'visual', 'av'\); got 'audiovisual'"),
        ({"task": "mass", "n_classes": 7}, r"'task' must be one of .*'mass'"),
        ({"task": "material"}, "'n_classes' is required"),
        ({"task": "material", "n_classes": 1}, "'n_classes' must be an integer >= 2; got 1"),
        ({"task": "attributes", "n_classes": 7}, "applies only to task='material'"),
        ({"n_classes": 7, "n_slots": 0}, "'n_slots' must be an integer >= 1; got 0"),
        ({"modality": "audio", "n_classes": 7, "frame_pooling": "median"}, "frame_pooling"),
    ],
)
def test_two_stream_rejects_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TwoStreamNet(**kwargs)


def test_two_stream_rejects_missing_or_mismatched_inputs():
    net = TwoStreamNet(modality="av", n_classes=7).eval()
    with pytest.raises(ValueError, match="needs 'image'"):
        net(audio=audio(1, 0.5))
    with pytest.raises(ValueError, match="batch sizes differ"):
        net(audio=audio(2, 0.5), image=images(1, 3, 64, 64))


def test_gradients_reach_both_streams_in_av_mode():
    torch.manual_seed(0)
    net = TwoStreamNet(modality="av", task="material", n_slots=2, n_classes=7).train()
    logits = net(audio=audio(2, 1.0), image=images(2, 3, 64, 64))
    targets = torch.tensor([[0, 3], [6, -1]])
    mask = torch.tensor([[True, True], [True, False]])
    net.loss(logits, targets, mask).backward()
    for name, parameter in [
        ("audio conv1", net.audio_stream.conv1.conv.weight),
        ("audio conv7", net.audio_stream.conv7.conv.weight),
        ("visual conv1", net.visual_stream.backbone.conv1.weight),
        ("visual layer4", net.visual_stream.backbone.layer4[1].conv2.weight),
        ("head", net.head.weight),
    ]:
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_masked_slot_gets_no_gradient_through_the_head():
    torch.manual_seed(0)
    n_slots, n_classes = 3, 5
    net = TwoStreamNet(modality="visual", task="material", n_slots=n_slots, n_classes=n_classes).train()
    logits = net(image=images(2, 3, 64, 64))
    mask = torch.tensor([[True, True, False], [True, False, False]])  # slot 2 absent everywhere
    net.loss(logits, torch.tensor([[1, 2, -1], [4, -1, -1]]), mask).backward()
    rows = net.head.weight.grad.reshape(n_slots, n_classes, -1)
    assert rows[2].abs().max() == 0
    assert rows[0].abs().sum() > 0 and rows[1].abs().sum() > 0


# --------------------------------------------------------------------------- masked losses


def test_material_loss_ignores_masked_slots():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 7, requires_grad=True)
    mask = torch.tensor([[True, False, True], [False, True, False]])
    targets = torch.tensor([[1, 0, 6], [0, 2, 0]])
    loss = masked_material_loss(logits, targets, mask)
    present = mask.nonzero(as_tuple=True)
    expected = F.cross_entropy(logits.detach()[present], targets[present])
    torch.testing.assert_close(loss.detach(), expected, rtol=0, atol=0)
    loss.backward()
    assert logits.grad[~mask].abs().max() == 0
    assert logits.grad[mask].abs().min() > 0
    for padding in (3, -1, 99):  # absent slots' targets are never read, even when out of range
        changed = targets.clone()
        changed[~mask] = padding
        assert masked_material_loss(logits, changed, mask).item() == loss.item()


def test_attribute_loss_ignores_masked_slots():
    torch.manual_seed(0)
    logits = torch.randn(2, 2, 9, requires_grad=True)
    mask = torch.tensor([[True, False], [True, True]])
    targets = (torch.rand(2, 2, 9) > 0.5).float()
    loss = masked_attribute_loss(logits, targets, mask)
    expected = F.binary_cross_entropy_with_logits(logits.detach()[mask], targets[mask])
    torch.testing.assert_close(loss.detach(), expected, rtol=0, atol=0)
    loss.backward()
    assert logits.grad[~mask].abs().max() == 0
    changed = targets.clone()
    changed[~mask] = 1.0 - changed[~mask]
    assert masked_attribute_loss(logits, changed, mask).item() == loss.item()
    assert masked_attribute_loss(logits, targets.bool(), mask).item() == loss.item()


def test_all_masked_batch_gives_zero_loss_and_zero_gradient():
    logits = torch.randn(2, 3, 4, requires_grad=True)
    mask = torch.zeros(2, 3, dtype=torch.bool)
    loss = masked_material_loss(logits, torch.full((2, 3), -1), mask)
    loss.backward()
    assert loss.item() == 0.0 and logits.grad.abs().max() == 0
    assert np.isnan(masked_material_accuracy(logits, torch.zeros(2, 3, dtype=torch.long), mask))


@pytest.mark.parametrize(
    "targets, mask, message",
    [
        (torch.tensor([[7, 0]]), torch.tensor([[True, False]]), r"\[0, 7\); got \[7\]"),
        (torch.tensor([[0.0, 1.0]]), torch.tensor([[True, True]]), "integer class indices"),
        (torch.tensor([0, 1]), torch.tensor([[True, True]]), r"\(batch, n_slots\) = \(1, 2\)"),
        (torch.tensor([[0, 1]]), torch.tensor([True, True]), r"'slot_mask' must have shape"),
        (torch.tensor([[0, 1]]), torch.tensor([[2, 1]]), "boolean"),
    ],
)
def test_material_loss_rejects_bad_inputs(targets, mask, message):
    with pytest.raises(ValueError, match=message):
        masked_material_loss(torch.zeros(1, 2, 7), targets, mask)


def test_attribute_loss_rejects_bad_targets():
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        masked_attribute_loss(torch.zeros(1, 1, 9), torch.full((1, 1, 9), 2.0), torch.tensor([[True]]))
    with pytest.raises(ValueError, match="shape of 'logits'"):
        masked_attribute_loss(torch.zeros(1, 1, 9), torch.zeros(1, 9), torch.tensor([[True]]))


def test_masked_accuracies():
    logits = torch.tensor([[[5.0, 0.0, 0.0], [0.0, 5.0, 0.0]], [[0.0, 0.0, 5.0], [5.0, 0.0, 0.0]]])
    targets = torch.tensor([[0, 0], [2, 1]])  # slot (0,1) wrong, (1,1) wrong but masked
    mask = torch.tensor([[1, 1], [1, 0]])  # 0/1 masks are accepted
    assert masked_material_accuracy(logits, targets, mask) == pytest.approx(2 / 3)

    attribute_logits = torch.tensor([[[3.0, -3.0], [3.0, 3.0]]])
    attribute_targets = torch.tensor([[[1.0, 1.0], [0.0, 0.0]]])
    per_attribute = masked_attribute_accuracy(attribute_logits, attribute_targets, torch.tensor([[True, False]]))
    torch.testing.assert_close(per_attribute, torch.tensor([1.0, 0.0]), rtol=0, atol=0)


def test_hungarian_matching_finds_the_permutation_and_makes_the_loss_order_free():
    from av_models.losses import gather_slots, match_slots

    generator = torch.Generator().manual_seed(0)
    # clip 0: slots predict classes 2, 0, 1 confidently; its objects are listed as 0, 1, 2 -> slots get 1, 2, 0
    logits = torch.full((2, 3, 4), -5.0)
    for slot, cls in enumerate((2, 0, 1)):
        logits[0, slot, cls] = 5.0
    logits[1] = torch.randn(3, 4, generator=generator)
    targets = torch.tensor([[0, 1, 2], [3, 1, -100]])
    mask = torch.tensor([[True, True, True], [True, True, False]])
    index = match_slots(logits, targets, mask, task="material")
    assert index[0].tolist() == [2, 0, 1]
    matched_targets, matched_mask = gather_slots(targets, index), gather_slots(mask, index)
    assert matched_targets[0].tolist() == [2, 0, 1] and matched_mask.sum() == mask.sum()
    assert sorted(matched_targets[1][matched_mask[1]].tolist()) == [1, 3]  # clip 1: its two objects, once each
    matched = masked_material_loss(logits, matched_targets, matched_mask)
    assert matched <= masked_material_loss(logits, targets, mask)
    # listing the objects in another order changes nothing once matched
    swapped, swapped_mask = torch.tensor([[2, 0, 1], [1, -100, 3]]), torch.tensor([[True] * 3, [True, False, True]])
    again = match_slots(logits, swapped, swapped_mask, task="material")
    torch.testing.assert_close(masked_material_loss(logits, gather_slots(swapped, again), gather_slots(swapped_mask, again)),
                               matched, rtol=0, atol=0)
    # attributes: the least-BCE assignment, by brute force over the 3! orders
    attribute_logits = torch.randn(1, 3, 9, generator=generator)
    attribute_targets = torch.randint(0, 2, (1, 3, 9), generator=generator).float()
    all_present = torch.ones(1, 3, dtype=torch.bool)
    index = match_slots(attribute_logits, attribute_targets, all_present, task="attributes")
    import itertools

    best = min(itertools.permutations(range(3)), key=lambda p: float(masked_attribute_loss(
        attribute_logits, attribute_targets[:, list(p)], all_present)))
    assert index[0].tolist() == list(best)
    with pytest.raises(ValueError, match="'task' must be 'material' or 'attributes'"):
        match_slots(logits, targets, mask, task="size")


def test_view_consistency_loss_is_nt_xent_and_rewards_views_that_agree():
    """NT-Xent against a loop over rows written from its definition (Chen et al. 2020, eq. 1); views that
    match score lower than views paired at random; one clip gives a zero that backpropagates."""
    from av_models.losses import view_consistency_loss

    generator = torch.Generator().manual_seed(0)
    first, second = torch.randn(5, 8, generator=generator), torch.randn(5, 8, generator=generator)
    z = F.normalize(torch.cat([first, second]).double(), dim=1)
    expected = 0.0
    for i in range(10):
        partner = (i + 5) % 10
        others = [j for j in range(10) if j != i]
        logits = torch.stack([z[i] @ z[j] / 0.5 for j in others])
        expected += -(z[i] @ z[partner] / 0.5 - torch.logsumexp(logits, 0))
    got = view_consistency_loss(first, second, temperature=0.5)
    torch.testing.assert_close(got.double(), expected / 10, rtol=1e-5, atol=1e-6)
    near = first + 0.01 * torch.randn(5, 8, generator=generator)
    assert view_consistency_loss(first, near) < 0.1 and view_consistency_loss(first, second) > 1.0
    one = torch.randn(1, 8, requires_grad=True)
    zero = view_consistency_loss(one, one * 2)
    zero.backward()
    assert float(zero) == 0.0 and torch.equal(one.grad, torch.zeros_like(one))
    with pytest.raises(ValueError, match="same shape"):
        view_consistency_loss(first, second[:4])
    with pytest.raises(ValueError, match="shape \\(batch, dim\\)"):
        view_consistency_loss(first[0], second[0])
    with pytest.raises(ValueError, match="'temperature' must be a number > 0"):
        view_consistency_loss(first, second, temperature=0.0)


def test_forward_with_embedding_gives_the_fused_vector_of_embed():
    torch.manual_seed(0)
    net = TwoStreamNet(modality="audio", n_classes=4, n_slots=2, aux_heads=("decay",)).eval()
    x = audio(3, 0.5)
    logits, aux, embedding = net(audio=x, with_embedding=True)
    assert aux == {} and torch.equal(logits, net(audio=x)) and torch.equal(embedding, net.embed(audio=x))
    logits, aux, _ = net(audio=x, with_aux=True, with_embedding=True)
    assert set(aux) == {"decay"} and torch.equal(aux["decay"], net(audio=x, with_aux=True)[1]["decay"])


# --------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip(tmp_path, soundnet_no_conv8_eval):
    path = tmp_path / "run" / "soundnet.pt"
    config = {"lr": 0.001, "momentum": 0.9, "batch_size": 16, "layers": ["conv5", "conv7"], "note": None}
    assert save_checkpoint(path, soundnet_no_conv8_eval, config) == path
    assert [p.name for p in path.parent.iterdir()] == ["soundnet.pt"]  # no temporary file left behind
    state_dict, loaded_config = load_checkpoint(path, expected_model=SoundNet8(include_conv8=False))
    assert loaded_config == config
    for name, tensor in soundnet_no_conv8_eval.state_dict().items():
        torch.testing.assert_close(state_dict[name], tensor, rtol=0, atol=0)
    rebuilt = soundnet8(weights=path).eval()  # include_conv8=False comes from the file
    assert not rebuilt.include_conv8
    x = audio(1, 0.5)
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x), soundnet_no_conv8_eval(x), rtol=0, atol=0)


def test_two_stream_checkpoint_round_trip_through_the_registry(tmp_path):
    torch.manual_seed(0)
    net = get_model("two_stream_net", modality="visual", task="attributes", n_slots=2, visual_in_channels=1).eval()
    path = save_checkpoint(tmp_path / "net.pt", net, {"epoch": 3})
    rebuilt = get_model("two_stream_net", weights=path).eval()
    assert rebuilt.model_kwargs == net.model_kwargs
    x = images(1, 1, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(image=x), net(image=x), rtol=0, atol=0)
    with pytest.raises(ValueError, match="The parameter 'n_slots' expected value 2"):
        two_stream_net(weights=path, n_slots=3)


def test_contradicting_argument_raises_and_free_one_is_allowed(tmp_path, soundnet_no_conv8_eval):
    path = save_checkpoint(tmp_path / "s.pt", soundnet_no_conv8_eval, {})
    with pytest.raises(ValueError, match="'input_scale' expected value 256.0.*got 1.0"):
        soundnet8(weights=path, input_scale=1.0)
    assert soundnet8(weights=path, short_clip="raise").short_clip == "raise"


def test_missing_checkpoint_file(tmp_path):
    with pytest.raises(CheckpointError, match="not found.*nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="not found"):
        soundnet8(weights=str(tmp_path / "nope.pt"))


def test_corrupt_checkpoint_files(tmp_path, soundnet_no_conv8_eval):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="garbage.pt: not a readable PyTorch checkpoint"):
        load_checkpoint(garbage)

    good = save_checkpoint(tmp_path / "good.pt", soundnet_no_conv8_eval, {})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated.pt: not a readable"):
        soundnet8(weights=truncated)

    unsafe = tmp_path / "unsafe.pt"
    torch.save({"state_dict": soundnet_no_conv8_eval.state_dict(), "extra": Path("x")}, unsafe)
    with pytest.raises(CheckpointError, match="weights_only=True"):
        load_checkpoint(unsafe)

    not_a_state_dict = tmp_path / "list.pt"
    torch.save([1, 2, 3], not_a_state_dict)
    with pytest.raises(CheckpointError, match="holds a list"):
        load_checkpoint(not_a_state_dict)


def test_mismatched_state_dict_lists_keys_and_shapes(tmp_path, soundnet_no_conv8_eval):
    path = tmp_path / "bare.pt"
    torch.save(soundnet_no_conv8_eval.state_dict(), path)  # a bare state dict, conv8 missing
    with pytest.raises(CheckpointError, match=r"does not match SoundNet8: 4 missing key\(s\): conv8_objects.conv.weight"):
        load_checkpoint(path, expected_model=SoundNet8(include_conv8=True))

    state = soundnet_no_conv8_eval.state_dict()
    state["conv1.conv.weight"] = torch.zeros(16, 1, 32)
    state["module.extra"] = torch.zeros(1)
    torch.save(state, path)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path, expected_model=SoundNet8(include_conv8=False))
    message = str(info.value)
    assert "1 unexpected key(s): module.extra" in message
    assert "conv1.conv.weight: file (16, 1, 32) vs model (16, 1, 64)" in message
    assert isinstance(info.value, ValueError)


def test_checkpoint_of_another_model_is_refused(tmp_path, visual_eval):
    path = save_checkpoint(tmp_path / "visual.pt", visual_eval, {})
    with pytest.raises(CheckpointError, match="'resnet18_visual', not 'soundnet8'"):
        soundnet8(weights=path)


def test_checkpoint_config_must_be_plain(tmp_path, soundnet_no_conv8_eval):
    with pytest.raises(ValueError, match=r"'config.paths\[0\]'.*PosixPath"):
        save_checkpoint(tmp_path / "x.pt", soundnet_no_conv8_eval, {"paths": [Path("a")]})
    assert not (tmp_path / "x.pt").exists()


def test_visual_builder_reads_torchvision_state_dicts(tmp_path):
    torch.manual_seed(0)
    reference = resnet18(weights=None).eval()
    path = tmp_path / "resnet18.pth"
    torch.save(reference.state_dict(), path)
    model = resnet18_visual(weights=path).eval()
    x = images(1, 3, 64, 64)
    with torch.no_grad():
        reference.fc = nn.Identity()
        torch.testing.assert_close(model(x), reference(x), rtol=0, atol=0)
    with pytest.raises(CheckpointError, match="backbone.conv1.weight: file \\(64, 3, 7, 7\\) vs model \\(64, 1, 7, 7\\)"):
        resnet18_visual(weights=path, in_channels=1)


def test_weight_enums_never_download():
    with pytest.raises(NotImplementedError, match="cannot be downloaded"):
        soundnet8(weights=SoundNet8_Weights.AYTAR2016_FLICKR)
    with pytest.raises(NotImplementedError, match="cannot be downloaded"):
        soundnet8(weights="SoundNet8_Weights.AYTAR2016_FLICKR")
    with pytest.raises(NotImplementedError, match="would be downloaded"):
        resnet18_visual(weights=ResNet18_Weights.IMAGENET1K_V1)


# --------------------------------------------------------------------------- registry and features


def test_registry():
    assert {"soundnet8", "resnet18_visual", "two_stream_net"} <= set(list_models())
    assert isinstance(get_model("resnet18_visual", in_channels=1), VisualStream)
    with pytest.raises(ValueError, match="unknown model name 'soundnet5'.*soundnet8"):
        get_model("soundnet5")


@pytest.mark.parametrize(
    "layer, time_pooling, width",
    [("conv5", "max", 256), ("conv5", "mean", 256), ("conv5", "mean_max", 512), ("pool2", "mean", 32), ("embedding", "max", 1024)],
)
def test_extract_features_shapes(layer, time_pooling, width, soundnet_no_conv8_eval):
    rows = extract_features(soundnet_no_conv8_eval, audio(2, 1.0).numpy(), layer=layer, time_pooling=time_pooling)
    assert isinstance(rows, np.ndarray) and rows.shape == (2, width) and rows.dtype == np.float32


def test_extract_features_conv7_max_is_the_embedding_and_restores_mode():
    torch.manual_seed(0)
    model = SoundNet8(include_conv8=False).train()
    model.conv3.bn.eval()  # a mixed state must come back exactly
    x = audio(2, 0.5)
    rows = extract_features(model, x, layer="conv7", time_pooling="max")
    assert model.training and not model.conv3.bn.training and model.conv4.bn.training
    model.eval()
    with torch.no_grad():
        np.testing.assert_array_equal(rows, model(x).numpy())
    chunked = extract_features(model, x, layer="conv7", batch_size=1)
    # Batch 1 against batch 2: same math, possibly another summation order.
    np.testing.assert_allclose(chunked, rows, rtol=float32_atol(1e3), atol=float32_atol(1e3))


def test_extract_features_from_the_two_stream_net():
    torch.manual_seed(0)
    net = TwoStreamNet(modality="av", n_classes=7).train()
    batch = {"audio": audio(2, 0.5), "image": images(2, 3, 64, 64)}
    fused = extract_features(net, batch, layer="fused")
    assert fused.shape == (2, 1536) and net.training
    assert extract_features(net, batch, layer="audio.conv6", time_pooling="mean_max").shape == (2, 1024)
    assert extract_features(net, batch, layer="visual.embedding").shape == (2, 512)
    np.testing.assert_array_equal(extract_features(net, batch, layer="audio.embedding"), fused[:, :1024])
    with pytest.raises(ValueError, match="unknown layer 'visual.conv1'.*known: fused"):
        extract_features(net, batch, layer="visual.conv1")
    with pytest.raises(ValueError, match="time_pooling"):
        extract_features(net, batch, layer="fused", time_pooling="median")
    with pytest.raises(NotImplementedError, match="Linear"):
        extract_features(nn.Linear(2, 2), torch.zeros(1, 2), layer="fused")


def test_no_gradients_recorded_by_extract_features(soundnet_no_conv8_eval):
    for parameter in soundnet_no_conv8_eval.parameters():
        parameter.grad = None
    extract_features(soundnet_no_conv8_eval, audio(1, 0.5), layer="conv7")
    assert all(parameter.grad is None for parameter in soundnet_no_conv8_eval.parameters())


def test_atomic_save_leaves_old_file_when_writing_fails(tmp_path, soundnet_no_conv8_eval, monkeypatch):
    path = save_checkpoint(tmp_path / "c.pt", soundnet_no_conv8_eval, {"epoch": 1})
    before = path.read_bytes()

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, soundnet_no_conv8_eval, {"epoch": 2})
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]


# --------------------------------------------------------------------------- log-mel CNN and auxiliary heads


def _logmel_frames(n_samples: int) -> int:
    """Centred STFT frames of hop 256 (torch.stft with center=True): 1 + n // hop."""
    return 1 + n_samples // 256


def test_logmel_cnn_layer_shapes_and_embedding():
    from av_models.logmel import LogMelCNN

    torch.manual_seed(0)
    net = LogMelCNN().eval()
    x = audio(2, 1.0)
    # channels (the documented table) and time after 2x2 pools after conv1, conv2, conv4, conv6 (floor)
    expected_channels = {"conv1": 16, "conv2": 32, "conv3": 64, "conv4": 64, "conv5": 128, "conv6": 128, "conv7": 256}
    frames = _logmel_frames(x.shape[1])
    expected_time = {"conv1": frames, "conv2": frames // 2, "conv3": frames // 4, "conv4": frames // 4,
                     "conv5": frames // 8, "conv6": frames // 8, "conv7": frames // 16}
    with torch.no_grad():
        out = net.features(x, layers=net.layer_names)
        assert list(out) == [f"conv{k}" for k in range(1, 8)]
        for name, value in out.items():
            assert tuple(value.shape) == (2, expected_channels[name], expected_time[name]), name
        embedding = net(x)
        torch.testing.assert_close(embedding, out["conv7"].amax(dim=-1), rtol=0, atol=0)
        assert net.log_mel(x).shape == (2, 1, 64, frames)
        assert net(audio(1, 0.05)).shape == (1, 256)  # shorter than 3,840 samples: padded
    with pytest.raises(ValueError, match="at least 3840"):
        LogMelCNN(short_clip="raise")(audio(1, 0.05))
    with pytest.raises(ValueError, match="unknown LogMelCNN layer.*pool2"):
        net.features(x, layers=("pool2",))


def test_logmel_cnn_registry_checkpoint_and_feature_network(tmp_path):
    from av_models.features import extract_soundnet_layers, load_audio_network, random_audio_network
    from av_models.logmel import LogMelCNN

    torch.manual_seed(0)
    net = get_model("logmel_cnn", temporal_pooling="mean").eval()
    assert isinstance(net, LogMelCNN) and "logmel_cnn" in list_models()
    path = save_checkpoint(tmp_path / "logmel.pt", net, {})
    rebuilt = get_model("logmel_cnn", weights=path).eval()
    assert rebuilt.temporal_pooling == "mean"
    x = audio(2, 0.5)
    with torch.no_grad():
        torch.testing.assert_close(rebuilt(x), net(x), rtol=0, atol=0)
    # a two-stream net with the log-mel stream: the checkpoint rebuilds it, and features come from its layers
    two = TwoStreamNet(modality="audio", n_classes=4, audio_model="logmel_cnn").eval()
    assert two.fused_dim == 256 and two.model_kwargs["audio_model"] == "logmel_cnn"
    two_path = save_checkpoint(tmp_path / "two.pt", two, {})
    network = load_audio_network(two_path)
    assert isinstance(network.model, LogMelCNN) and "logmel_cnn" in network.description
    rows = extract_soundnet_layers(network.model, x, layers=("conv5", "conv6", "conv7"))
    assert {k: v.shape for k, v in rows.items()} == {"conv5": (2, 128), "conv6": (2, 128), "conv7": (2, 256)}
    np.testing.assert_array_equal(rows["conv7"], two.audio_stream(x).detach().numpy())
    random = random_audio_network(network, seed=1)
    assert isinstance(random.model, LogMelCNN)
    from av_models.features import audio_architecture, resolve_layers

    assert audio_architecture(network.model) == "logmel_cnn"
    assert resolve_layers("all", architecture="logmel_cnn") == tuple(f"conv{k}" for k in range(1, 8))
    assert extract_features(network.model, x, layer="conv5", time_pooling="mean_max").shape == (2, 256)
    bare = tmp_path / "bare.pt"
    torch.save(net.state_dict(), bare)
    assert isinstance(load_audio_network(bare).model, LogMelCNN)


def test_two_stream_defaults_store_no_new_arguments():
    """Without the log-mel stream or auxiliary heads, the constructor arguments (stored in checkpoints) and
    the state dict are what they were before either existed."""
    net = TwoStreamNet(modality="audio", n_classes=4)
    assert "audio_model" not in net.model_kwargs and "aux_heads" not in net.model_kwargs
    assert net.aux is None and not any(key.startswith("aux") for key in net.state_dict())


def test_aux_heads_outputs_and_losses_are_finite():
    from av_models.aux_targets import aux_losses

    torch.manual_seed(0)
    net = TwoStreamNet(modality="audio", n_classes=4, n_slots=2, aux_heads=("decay", "centroid", "attributes"))
    x = audio(3, 0.5)
    logits, aux = net(audio=x, with_aux=True)
    assert logits.shape == (3, 2, 4)
    assert {k: tuple(v.shape) for k, v in aux.items()} == {"decay": (3, 1), "centroid": (3, 1), "attributes": (3, 2, 9)}
    batch = {"audio": torch.cat([x[:2], torch.zeros(1, x.shape[1])]),  # a silent clip too
             "attributes": torch.randint(0, 2, (3, 2, 9)).float(), "slot_mask": torch.tensor([[1, 0], [1, 1], [1, 0]]).bool()}
    losses = aux_losses(aux, batch)
    assert set(losses) == {"decay", "centroid", "attributes"}
    total = sum(losses.values())
    assert torch.isfinite(total)
    total.backward()
    assert all(torch.isfinite(p.grad).all() for p in net.aux.parameters())
    with pytest.raises(ValueError, match="'aux_heads' must be distinct names"):
        TwoStreamNet(modality="audio", n_classes=4, aux_heads=("size",))
    with pytest.raises(ValueError, match="task's targets"):
        TwoStreamNet(modality="audio", task="attributes", aux_heads=("attributes",))


@pytest.mark.parametrize("t60_s", [0.2, 0.8])
def test_decay_and_centroid_targets_of_known_signals(t60_s):
    """An exponentially decaying 2 kHz sine: amplitude falls 60 dB in ``t60_s``, so the target is
    ln(60 / t60_s / 60) = -ln(t60_s); its centroid is 2 kHz, ln(2)."""
    from av_models.aux_targets import centroid_target, decay_target

    t = torch.arange(2 * SAMPLE_RATE_HZ, dtype=torch.float64) / SAMPLE_RATE_HZ
    tau = t60_s / (3 * np.log(10))  # exp(-t / tau) is -60 dB at t60_s
    x = (torch.sin(2 * np.pi * 2000.0 * t) * torch.exp(-t / tau)).float()[None]
    # 10 % in T60: frames of 1,024 samples average the envelope, and the fit range is -5..-25 dB
    assert float(decay_target(x)) == pytest.approx(-np.log(t60_s), abs=0.1)
    assert float(centroid_target(x)) == pytest.approx(np.log(2.0), abs=0.02)
    assert float(centroid_target(torch.zeros(1, 2048))) == 0.0
    assert np.isfinite(float(decay_target(torch.zeros(1, 2048))))
