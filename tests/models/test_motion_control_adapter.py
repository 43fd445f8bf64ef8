"""MotionControlAdapter (OMCM): shapes per down block, broadcast, gradients, save/load, bad inputs."""

import pytest
import torch
from diffusers import T2IAdapter

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.pipelines import presets


def tiny_config() -> dict:
    return presets.tiny_config()["motion_control_adapter"]


def sd15_config() -> dict:
    return presets.sd15_config()["motion_control_adapter"]


def _adapter() -> MotionControlAdapter:
    torch.manual_seed(0)
    return MotionControlAdapter(**tiny_config())


def test_features_have_the_down_block_shapes():
    adapter = _adapter()
    features = adapter(torch.rand(2, 3, 5, 64, 96))
    # Stage i: channels[i] channels at (H, W) / (8 * 2**i), frames folded into the batch as b * F + f.
    assert [tuple(f.shape) for f in features] == [(10, 16, 8, 12), (10, 32, 4, 6)]


def test_frames_are_encoded_independently_in_batch_major_order():
    adapter = _adapter()
    video = torch.rand(2, 3, 3, 32, 32)
    features = adapter(video)
    single = adapter(video[1, :, 2][None, :, None])  # batch 1, frame 2 alone
    for full, one in zip(features, single):
        torch.testing.assert_close(full[1 * 3 + 2], one[0])


def test_single_image_is_broadcast_over_frames():
    adapter = _adapter()
    image = torch.rand(2, 3, 32, 32)
    broadcast = adapter(image, num_frames=4)
    repeated = adapter(image[:, :, None].expand(-1, -1, 4, -1, -1))
    for a, b in zip(broadcast, repeated):
        torch.testing.assert_close(a, b)


def test_forward_backward_reaches_every_parameter():
    adapter = _adapter()
    loss = sum(f.square().mean() for f in adapter(torch.rand(1, 3, 2, 32, 32)))
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in adapter.parameters())


def test_save_load_round_trip(tmp_path):
    adapter = _adapter()
    adapter.save_pretrained(tmp_path)
    loaded = MotionControlAdapter.from_pretrained(tmp_path)
    x = torch.rand(1, 3, 2, 32, 32)
    for a, b in zip(adapter(x), loaded(x)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert loaded.config.channels == tiny_config()["channels"]


def test_t2i_adapter_weights_load_unchanged():
    torch.manual_seed(1)
    t2i = T2IAdapter(**tiny_config())
    adapter = _adapter()
    adapter.load_state_dict(t2i.state_dict())  # same module tree: a T2I-Adapter can initialise the OMCM
    x = torch.rand(1, 3, 32, 32)
    for a, b in zip(adapter(x, num_frames=1), t2i(x)):
        torch.testing.assert_close(a, b)


def test_sd15_config_matches_sd15_channels():
    assert sd15_config()["channels"] == [320, 640, 1280, 1280]
    assert sd15_config()["downscale_factor"] == 8


@pytest.mark.parametrize(
    ("shape", "num_frames", "match"),
    [
        ((1, 4, 2, 32, 32), None, "expected \\(B, 3, F, H, W\\)"),
        ((1, 3, 32, 32), None, "num_frames >= 1"),
        ((1, 3, 2, 36, 32), None, "divisible by 8"),
        ((1, 3, 2, 32, 32), 3, "expected 3 frames, got 2"),
        ((3, 32, 32), None, "expected \\(B, 3, F, H, W\\)"),
    ],
)
def test_bad_inputs_raise_value_error(shape, num_frames, match):
    with pytest.raises(ValueError, match=match):
        _adapter()(torch.rand(*shape), num_frames=num_frames)


def test_other_adapter_types_are_refused():
    with pytest.raises(ValueError, match="full_adapter"):
        MotionControlAdapter(**tiny_config(), adapter_type="light_adapter")


def test_zero_output_convs_start_at_exactly_zero_and_then_learn(tmp_path):
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**tiny_config(), zero_output_convs=True)
    x = torch.rand(2, 3, 3, 32, 32)
    features = adapter(x)
    assert [tuple(f.shape) for f in features] == [(6, 16, 4, 4), (6, 32, 2, 2)]
    assert all(not f.any() for f in features)
    assert all(not f.any() for f in adapter(x[:, :, 0], num_frames=3))
    optimizer = torch.optim.SGD(adapter.parameters(), lr=0.1)
    sum((f - 1.0).square().mean() for f in features).backward()
    assert all(conv.weight.grad.abs().sum() > 0 for conv in adapter.output_convs)  # the zero convs get gradients
    optimizer.step()
    assert all(f.abs().sum() > 0 for f in adapter(x))
    adapter.save_pretrained(tmp_path)
    loaded = MotionControlAdapter.from_pretrained(tmp_path)
    assert loaded.config.zero_output_convs
    for a, b in zip(adapter(x), loaded(x)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_sketch_condition_takes_one_channel_and_is_checked():
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**{**tiny_config(), "in_channels": 1}, condition="sketch")
    assert [tuple(f.shape) for f in adapter(torch.rand(1, 1, 2, 32, 32))] == [(2, 16, 4, 4), (2, 32, 2, 2)]
    with pytest.raises(ValueError, match="condition='sketch', in_channels=3"):
        MotionControlAdapter(**tiny_config(), condition="sketch")
    with pytest.raises(ValueError, match="condition='flow'"):
        MotionControlAdapter(**tiny_config(), condition="flow")


def test_adapter_input_from_frames_is_the_readers_layout_to_the_adapters():
    from smoke_video.models.motion_control_adapter import adapter_input_from_frames

    reader = torch.rand(2, 4, 3, 16, 8) * 2 - 1  # (B, F, C, H, W) in [-1, 1], the dataset reader's psi_image
    out = adapter_input_from_frames(reader)
    assert out.shape == (2, 3, 4, 16, 8) and 0.0 <= float(out.min()) <= float(out.max()) <= 1.0
    torch.testing.assert_close(out[1, 2, 3], (reader[1, 3, 2] + 1) / 2)
    sketch = torch.rand(4, 1, 16, 8)  # one clip (F, C, H, W) of sketches in [0, 1]
    torch.testing.assert_close(adapter_input_from_frames(sketch, value_range=(0.0, 1.0))[0, 0], sketch[:, 0])
    with pytest.raises(ValueError, match=r"expected \(B, F, C, H, W\)"):
        adapter_input_from_frames(torch.zeros(3, 16, 8))
