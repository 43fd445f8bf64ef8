"""UNetMotionControlModel: composition, OMCM injection point, timestep gate, first frame, save/load, freezing."""

import copy

import pytest
import torch
from diffusers import MotionAdapter, UNet2DConditionModel, UNetMotionModel

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import init_condition_channels


def tiny_config() -> dict:
    return presets.tiny_config()["motion_control_adapter"]


def tiny_unet2d_config() -> dict:
    return presets.tiny_config()["unet"]["unet2d"]


def tiny_motion_adapter_config() -> dict:
    return presets.tiny_config()["unet"]["motion_adapter"]


B, F, H, W = 2, 3, 8, 8  # latent batch, frames, height, width (images are 8x larger)


def _parts():
    torch.manual_seed(0)
    unet2d = UNet2DConditionModel(**tiny_unet2d_config())
    torch.manual_seed(0)
    motion_adapter = MotionAdapter(**tiny_motion_adapter_config())
    return unet2d, motion_adapter


@pytest.fixture(scope="module")
def unet() -> UNetMotionControlModel:
    model = UNetMotionControlModel.from_unet2d(*_parts())
    init_condition_channels(model, "random", seed=0)
    return model.eval()


@pytest.fixture(scope="module")
def features() -> list[torch.Tensor]:
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**tiny_config())
    torch.manual_seed(1)
    with torch.no_grad():
        return adapter(torch.rand(B, 3, F, 8 * H, 8 * W))


def _inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    sample = torch.randn(B, 4, F, H, W, generator=g)
    text = torch.randn(B * F, 5, 32, generator=g)  # (B * F, L, D): one copy per frame, as in AnimateDiff
    first = torch.randn(B, 4, H, W, generator=g)
    return sample, text, first


@torch.no_grad()
def test_conversion_reproduces_animatediff_until_trained():
    unet2d, motion_adapter = _parts()
    ours = UNetMotionControlModel.from_unet2d(unet2d, motion_adapter).eval()
    reference = UNetMotionModel.from_unet2d(unet2d, motion_adapter).eval()
    sample, text, first = _inputs()
    expected = reference(sample, 999, text).sample
    # Zero-initialised condition channels: the first frame has no effect yet; nor do features below the threshold.
    torch.testing.assert_close(ours(sample, 999, text, first_frame_latents=first).sample, expected)
    assert ours.config.in_channels == 9
    assert torch.equal(ours.conv_in.weight[:, :4], unet2d.conv_in.weight)
    assert not ours.conv_in.weight[:, 4:].any()


def _attention_last_unet() -> UNetMotionControlModel:
    """The tiny layout with the block types swapped: a `DownBlockMotion` (no attention) that has a downsampler."""
    config = {
        **tiny_unet2d_config(),
        "down_block_types": ["DownBlock2D", "CrossAttnDownBlock2D"],
        "up_block_types": ["CrossAttnUpBlock2D", "UpBlock2D"],
    }
    torch.manual_seed(0)
    unet2d = UNet2DConditionModel(**config)
    torch.manual_seed(0)
    model = UNetMotionControlModel.from_unet2d(unet2d, MotionAdapter(**tiny_motion_adapter_config()))
    assert type(model.down_blocks[0]).__name__ == "DownBlockMotion" and model.down_blocks[0].downsamplers
    return model.eval()


@pytest.mark.parametrize("layout", ["attention_first", "attention_last"])
@torch.no_grad()
def test_feature_is_added_right_before_each_downsampler(unet, features, layout):
    """Down block i's downsampler (or, for the last block, the mid block) sees raw_i + s * f_i exactly."""
    unet = unet if layout == "attention_first" else _attention_last_unet()
    sample, text, first = _inputs()
    raw, fused = {}, {}
    handles = []
    for i, block in enumerate(unet.down_blocks):
        # prepend=True: runs before the model's own hook, so it sees the last motion module's raw output.
        handles.append(
            block.motion_modules[-1].register_forward_hook(
                lambda m, a, out, i=i: raw.__setitem__(i, out.clone()), prepend=True
            )
        )
        after = block.downsamplers[0] if block.downsamplers is not None else unet.mid_block
        handles.append(
            after.register_forward_pre_hook(
                lambda m, a, kw, i=i: fused.__setitem__(i, (a[0] if a else kw["hidden_states"]).clone()),
                with_kwargs=True,
            )
        )
    try:
        unet(sample, 999, text, first_frame_latents=first, motion_control_features=features, motion_scale=0.5)
    finally:
        for handle in handles:
            handle.remove()
    assert set(raw) == set(fused) == {0, 1}
    for i, feature in enumerate(features):
        torch.testing.assert_close(fused[i], raw[i] + 0.5 * feature)


@torch.no_grad()
def test_motion_scale_zero_and_no_features_agree_and_differ_from_scale_one(unet, features):
    sample, text, first = _inputs()
    base = unet(sample, 999, text, first_frame_latents=first).sample
    zero = unet(sample, 999, text, first_frame_latents=first, motion_control_features=features, motion_scale=0.0)
    one = unet(sample, 999, text, first_frame_latents=first, motion_control_features=features, motion_scale=1.0)
    torch.testing.assert_close(zero.sample, base, rtol=0, atol=0)
    assert (one.sample - base).abs().max() > 1e-3


@torch.no_grad()
def test_timestep_threshold_gates_each_sample(unet, features):
    sample, text, first = _inputs()
    kwargs = {"first_frame_latents": first}
    timesteps = torch.tensor([700, 699])  # at the threshold: applied; below it: not
    base = unet(sample, timesteps, text, **kwargs).sample
    gated = unet(sample, timesteps, text, motion_control_features=features, **kwargs).sample
    assert (gated[0] - base[0]).abs().max() > 1e-3
    torch.testing.assert_close(gated[1], base[1], rtol=0, atol=0)
    # A per-call threshold overrides the config's 700.
    lowered = unet(sample, timesteps, text, motion_control_features=features, motion_control_timestep_threshold=0)
    assert (lowered.sample[1] - unet(sample, timesteps, text).sample[1]).abs().max() > 1e-3
    assert unet.config.motion_control_timestep_threshold == 700


@torch.no_grad()
def test_first_frame_condition_changes_the_prediction(unet):
    sample, text, first = _inputs()
    without = unet(sample, 500, text).sample
    with_first = unet(sample, 500, text, first_frame_latents=first).sample
    other_first = unet(sample, 500, text, first_frame_latents=-first).sample
    assert (with_first - without).abs().max() > 1e-3
    assert (with_first - other_first).abs().max() > 1e-3


def test_forward_backward_trains_only_motion_control_weights(features):
    unet = UNetMotionControlModel.from_unet2d(*_parts())
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**tiny_config())
    trainable = unet.freeze_for_motion_control_training()
    assert trainable == [unet.conv_in.weight, unet.conv_in.bias]
    sample, text, first = _inputs()
    psi = torch.rand(B, 3, F, 8 * H, 8 * W)
    pred = unet(sample, 900, text, first_frame_latents=first, motion_control_features=adapter(psi)).sample
    pred.square().mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in adapter.parameters())
    assert unet.conv_in.weight.grad is not None
    assert all(p.grad is None for p in unet.down_blocks.parameters())
    with_motion = unet.freeze_for_motion_control_training(train_motion_modules=True)
    motion_params = {id(p) for n, p in unet.named_parameters() if "motion_modules" in n}
    assert {id(p) for p in with_motion} == motion_params | {id(unet.conv_in.weight), id(unet.conv_in.bias)}


def _adapter_grads(unet, checkpointing: bool) -> tuple[torch.Tensor, list[torch.Tensor]]:
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**tiny_config())
    unet.enable_gradient_checkpointing() if checkpointing else unet.disable_gradient_checkpointing()
    g = torch.Generator().manual_seed(3)
    b, f, h, w = 1, 2, 4, 4  # smaller than B, F, H, W: two backward passes
    sample, text, first = torch.randn(b, 4, f, h, w, generator=g), torch.randn(b * f, 5, 32, generator=g), None
    psi = torch.rand(b, 3, f, 8 * h, 8 * w, generator=g)
    pred = unet(sample, 900, text, first_frame_latents=first, motion_control_features=adapter(psi)).sample
    pred.square().mean().backward()
    return pred.detach(), [p.grad for p in adapter.parameters()]


def test_gradient_checkpointing_keeps_the_injection_and_its_gradients():
    unet = UNetMotionControlModel.from_unet2d(*_parts()).train()
    pred, grads = _adapter_grads(unet, checkpointing=False)
    pred_ckpt, grads_ckpt = _adapter_grads(unet, checkpointing=True)
    assert all(block.gradient_checkpointing for block in unet.down_blocks)
    torch.testing.assert_close(pred_ckpt, pred)
    assert all(g is not None and g.abs().sum() > 0 for g in grads_ckpt)
    for g, g_ckpt in zip(grads, grads_ckpt, strict=True):
        torch.testing.assert_close(g_ckpt, g)


@torch.no_grad()
def test_forward_chunking_and_deepcopy_keep_the_injection(unet, features):
    sample, text, first = _inputs()
    kwargs = {"first_frame_latents": first, "motion_control_features": features}
    expected = unet(sample, 999, text, **kwargs).sample  # differs from the featureless output (tested above)
    twin = copy.deepcopy(unet)  # e.g. an EMA copy: its hooks must read the copy's staged residuals
    torch.testing.assert_close(twin(sample, 999, text, **kwargs).sample, expected)
    twin.enable_forward_chunking(chunk_size=1, dim=1)
    torch.testing.assert_close(twin(sample, 999, text, **kwargs).sample, expected)


@torch.no_grad()
def test_a_reentrant_call_is_refused_not_mixed(unet, features):
    """Staged residuals belong to one call: a forward started inside another (as a second thread would) raises."""
    sample, text, first = _inputs()

    def nested_call(module, args, output):
        unet(sample, 999, text, first_frame_latents=first)

    handle = unet.down_blocks[0].register_forward_hook(nested_call)
    try:
        with pytest.raises(RuntimeError, match="re-entrant"):
            unet(sample, 999, text, first_frame_latents=first)  # no features: still one call at a time
    finally:
        handle.remove()
    torch.testing.assert_close(
        unet(sample, 999, text, first_frame_latents=first, motion_control_features=features).sample,
        unet(sample, 999, text, first_frame_latents=first, motion_control_features=features).sample,
    )


@torch.no_grad()
def test_save_load_round_trip(unet, features, tmp_path):
    unet.save_pretrained(tmp_path)
    loaded = UNetMotionControlModel.from_pretrained(tmp_path).eval()
    assert loaded.config.first_frame_conditioning and loaded.config.motion_control_timestep_threshold == 700
    sample, text, first = _inputs()
    kwargs = {"first_frame_latents": first, "motion_control_features": features}
    torch.testing.assert_close(loaded(sample, 999, text, **kwargs).sample, unet(sample, 999, text, **kwargs).sample)


@torch.no_grad()
def test_pia_motion_adapter_keeps_its_condition_weights():
    unet2d, _ = _parts()
    torch.manual_seed(0)
    pia = MotionAdapter(**tiny_motion_adapter_config(), conv_in_channels=9)
    model = UNetMotionControlModel.from_unet2d(unet2d, pia)
    assert torch.equal(model.conv_in.weight[:, :4], unet2d.conv_in.weight)
    assert torch.equal(model.conv_in.weight[:, 4:], pia.conv_in.weight[:, 4:])


def test_without_first_frame_conditioning_the_input_is_the_latent():
    unet2d, motion_adapter = _parts()
    model = UNetMotionControlModel.from_unet2d(unet2d, motion_adapter, first_frame_conditioning=False)
    assert model.config.in_channels == 4
    sample, text, _ = _inputs()
    with torch.no_grad():
        assert model(sample, 10, text).sample.shape == sample.shape


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"motion_control_features": "drop_one"}, "expected 2 maps, got 1"),
        ({"motion_control_features": "wrong_size"}, r"motion_control_features\[1\]: expected shape"),
        ({"first_frame_latents": torch.zeros(B, 4, H + 1, W)}, "first_frame_latents: expected"),
        ({"sample": torch.zeros(B, 9, F, H, W)}, "noisy latents"),
    ],
)
def test_bad_inputs_raise_value_error(unet, features, kwargs, match):
    sample, text, _ = _inputs()
    sample = kwargs.pop("sample", sample)
    if kwargs.get("motion_control_features") == "drop_one":
        kwargs["motion_control_features"] = features[:1]
    elif kwargs.get("motion_control_features") == "wrong_size":
        kwargs["motion_control_features"] = [features[0], features[1][..., :-1]]
    with pytest.raises(ValueError, match=match):
        unet(sample, 999, text, **kwargs)


def test_in_channels_must_match_the_conditioning():
    with pytest.raises(ValueError, match="expected in_channels=9"):
        UNetMotionControlModel(in_channels=4, out_channels=4)


@torch.no_grad()
def test_mid_block_injection_is_an_option_off_by_default(unet, features):
    """`motion_control_mid_block`: the mid block's output gets + s * f_last; off, the mid block is untouched."""
    sample, text, first = _inputs()
    kwargs = {"first_frame_latents": first, "motion_control_features": features, "motion_scale": 0.5}
    seen = {}

    def record(module, args, output):
        seen["raw"] = output.clone()

    def record_after(module, args, output):  # registered after the model's hook: sees the fused output
        seen["fused"] = output.clone()

    twin = copy.deepcopy(unet)
    before = twin.mid_block.register_forward_hook(record, prepend=True)
    after = twin.mid_block.register_forward_hook(record_after)
    try:
        off = twin(sample, 999, text, **kwargs).sample
        torch.testing.assert_close(seen["fused"], seen["raw"], rtol=0, atol=0)
        twin.register_to_config(motion_control_mid_block=True)
        on = twin(sample, 999, text, **kwargs).sample
        torch.testing.assert_close(seen["fused"], seen["raw"] + 0.5 * features[-1])
        below = twin(sample, 500, text, **kwargs).sample  # the timestep gate applies to it too
        torch.testing.assert_close(seen["fused"], seen["raw"], rtol=0, atol=0)
    finally:
        before.remove()
        after.remove()
    assert (on - off).abs().max() > 1e-4
    torch.testing.assert_close(below, unet(sample, 500, text, first_frame_latents=first).sample, rtol=0, atol=0)


def test_mid_block_option_is_saved_and_passed_by_from_unet2d(tmp_path):
    model = UNetMotionControlModel.from_unet2d(*_parts(), motion_control_mid_block=True)
    assert model.config.motion_control_mid_block
    model.save_pretrained(tmp_path)
    assert UNetMotionControlModel.from_pretrained(tmp_path).config.motion_control_mid_block


@torch.no_grad()
def test_zeroed_motion_modules_make_the_image_unet_per_frame():
    """AnimateDiff's zero-initialised motion modules: the video model equals the image U-Net applied to each frame."""
    from smoke_video.models.unet_motion_control import zero_init_motion_modules

    unet2d, motion_adapter = _parts()
    assert zero_init_motion_modules(motion_adapter) == 2 * 2 + 2 * 3 + 1  # down (2 per block), up (3), mid
    model = UNetMotionControlModel.from_unet2d(unet2d, motion_adapter).eval()
    assert zero_init_motion_modules(model) == 2 * 2 + 2 * 3 + 1  # down, up (layers + 1), mid
    sample, text, first = _inputs()
    video = model(sample, 999, text, first_frame_latents=first).sample  # (B, C, F, h, w)
    frames = sample.permute(0, 2, 1, 3, 4).reshape(B * F, 4, H, W)  # (B * F, C, h, w)
    per_frame = unet2d.eval()(frames, 999, text).sample.reshape(B, F, 4, H, W).permute(0, 2, 1, 3, 4)
    torch.testing.assert_close(video, per_frame, rtol=1e-4, atol=1e-5)
    assert all(not m.proj_out.weight.any() for n, m in model.named_modules() if n.endswith("motion_modules.0"))
