"""MotionControlVideoPipeline end to end with tiny random components (2 steps, CPU)."""

import numpy as np
import PIL.Image
import pytest
import torch
from diffusers import AnimateDiffPipeline, DiffusionPipeline

from smoke_video.pipelines.components import build_stage_components, build_video_base
from smoke_video.pipelines.latents import encode_video_frames
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.psi_image import psi_to_rgb


F, S = 4, 32  # frames, image size (latents 4x4)


@pytest.fixture(scope="module")
def components() -> dict:
    unet2d, motion_adapter = build_video_base("tiny", seed=0)
    return {**build_stage_components("video", "tiny", seed=0), "unet2d": unet2d, "motion_adapter": motion_adapter}


@pytest.fixture(scope="module")
def pipe(components) -> MotionControlVideoPipeline:
    kept = {k: v for k, v in components.items() if k not in ("unet2d", "motion_adapter")}
    pipeline = MotionControlVideoPipeline(**kept)
    pipeline.set_progress_bar_config(disable=True)
    return pipeline


def _inputs(seed: int = 0, **overrides) -> dict:
    g = torch.Generator().manual_seed(100 + seed)
    inputs = {
        "prompt": "white smoke rising",
        "first_frame": torch.rand(1, 3, S, S, generator=g),
        "psi_images": torch.rand(1, 3, F, S, S, generator=g),
        "num_frames": F,
        "num_inference_steps": 2,
        "guidance_scale": 7.5,
        "generator": torch.Generator().manual_seed(seed),
        "output_type": "pt",
    }
    inputs.update(overrides)
    return inputs


def _frames(pipe, **overrides) -> torch.Tensor:
    return pipe(**_inputs(**overrides)).frames


@pytest.fixture(scope="module")
def baseline(pipe) -> torch.Tensor:
    """The video of the default inputs (computed once, compared against by several tests)."""
    return _frames(pipe)


@pytest.mark.parametrize(
    ("output_type", "check"),
    [
        ("pt", lambda v: isinstance(v, torch.Tensor) and v.shape == (1, F, 3, S, S) and 0 <= v.min() <= v.max() <= 1),
        ("np", lambda v: isinstance(v, np.ndarray) and v.shape == (1, F, S, S, 3)),
        ("pil", lambda v: len(v) == 1 and len(v[0]) == F and v[0][0].size == (S, S)),
        ("latent", lambda v: isinstance(v, torch.Tensor) and v.shape == (1, 4, F, S // 8, S // 8)),
    ],
)
def test_output_types(pipe, output_type, check):
    assert check(_frames(pipe, output_type=output_type))


def test_same_generator_same_video_and_other_seed_differs(pipe, baseline):
    torch.testing.assert_close(_frames(pipe), baseline, rtol=0, atol=0)
    assert (baseline - _frames(pipe, generator=torch.Generator().manual_seed(1))).abs().max() > 1e-3


def test_motion_scale_controls_the_video(pipe, baseline):
    assert (_frames(pipe, motion_scale=0.0) - baseline).abs().max() > 1e-3  # baseline: motion_scale=1


def test_features_only_apply_above_the_threshold(pipe):
    # DDIM "linspace" with 2 steps samples t = 999 and t = 0: a threshold above both disables motion control.
    assert pipe.scheduler.config.timestep_spacing == "linspace"
    above_all = _frames(pipe, motion_control_timestep_threshold=1000)
    torch.testing.assert_close(above_all, _frames(pipe, motion_scale=0.0), rtol=0, atol=0)
    # Threshold 500 keeps t = 999 only: it differs from "never" and (the last DDIM step's eps barely matters at t = 0,
    # but the computation is deterministic, so any difference is the feature's) from "always".
    partial = _frames(pipe, motion_control_timestep_threshold=500)
    always = _frames(pipe, motion_control_timestep_threshold=0)
    assert (partial - above_all).abs().max() > 1e-3
    assert not torch.equal(partial, always)


def test_first_frame_changes_the_video(pipe):
    black = _frames(pipe, first_frame=torch.zeros(1, 3, S, S))
    white = _frames(pipe, first_frame=torch.ones(1, 3, S, S))
    assert (black - white).abs().mean() > 1e-3


def test_single_psi_image_is_broadcast(pipe):
    image = torch.rand(1, 3, S, S, generator=torch.Generator().manual_seed(5))
    single = _frames(pipe, psi_images=image)
    repeated = _frames(pipe, psi_images=image[:, :, None].repeat(1, 1, F, 1, 1))
    torch.testing.assert_close(single, repeated)


def test_numpy_and_pil_inputs_match_tensors(pipe):
    rng = np.random.default_rng(0)
    psi_rgb = psi_to_rgb(rng.standard_normal((F, S, S)))  # (F, H, W, 3) uint8
    first = (rng.random((S, S, 3)) * 255).astype(np.uint8)
    from_numpy = _frames(pipe, first_frame=first, psi_images=psi_rgb)
    from_pil = _frames(
        pipe, first_frame=PIL.Image.fromarray(first), psi_images=[PIL.Image.fromarray(p) for p in psi_rgb]
    )
    as_tensor = torch.from_numpy(psi_rgb).permute(3, 0, 1, 2)[None].float() / 255  # (1, 3, F, H, W)
    from_tensor = _frames(
        pipe, first_frame=torch.from_numpy(first).permute(2, 0, 1).float() / 255, psi_images=as_tensor
    )
    torch.testing.assert_close(from_numpy, from_tensor)
    torch.testing.assert_close(from_pil, from_tensor)


def test_inputs_of_another_size_are_resized(pipe):
    video = _frames(
        pipe, first_frame=torch.rand(1, 3, 48, 48), psi_images=torch.rand(1, 3, F, 20, 24), height=S, width=S
    )
    assert video.shape == (1, F, 3, S, S)


def test_latent_size_need_not_be_a_multiple_of_the_unet_downsampling(pipe):
    """40 px -> 5x5 latents, odd for the U-Net's stride-2 downsampler: the OMCM features still line up."""
    inputs = _inputs(first_frame=torch.rand(1, 3, 40, 40), psi_images=torch.rand(1, 3, F, 40, 40))
    video = pipe(**inputs).frames
    assert video.shape == (1, F, 3, 40, 40) and bool(torch.isfinite(video).all())
    without = pipe(**{**inputs, "generator": torch.Generator().manual_seed(0), "motion_scale": 0.0}).frames
    assert (video - without).abs().max() > 1e-4  # the features were added, not skipped


def test_guidance_and_negative_prompt_matter(pipe, baseline):
    guided = baseline
    assert (guided - _frames(pipe, guidance_scale=1.0)).abs().max() > 1e-3
    assert (guided - _frames(pipe, negative_prompt="dark blue")).abs().max() > 1e-3


def test_batch_of_prompts(pipe):
    video = _frames(
        pipe, prompt=["white smoke", "red smoke"], generator=[torch.Generator().manual_seed(i) for i in (0, 1)]
    )
    assert video.shape == (2, F, 3, S, S)
    assert (video[0] - video[1]).abs().max() > 1e-3


def test_callback_on_step_end_sees_and_replaces_latents(pipe):
    seen = []

    def callback(pipeline, step, timestep, tensors):
        seen.append((step, int(timestep), tuple(tensors["latents"].shape)))
        return {"latents": torch.zeros_like(tensors["latents"])}

    zeroed = _frames(pipe, output_type="latent", callback_on_step_end=callback)
    assert seen == [(0, 999, (1, 4, F, 4, 4)), (1, 0, (1, 4, F, 4, 4))]
    assert not zeroed.any()


def test_matches_diffusers_animatediff_without_motion_control(components):
    """Zero first-frame weights + motion_scale=0: exactly AnimateDiffPipeline on the same weights and noise."""
    from smoke_video.models.unet_motion_control import UNetMotionControlModel

    unet = UNetMotionControlModel.from_unet2d(components["unet2d"], components["motion_adapter"])  # zero channels
    ours = MotionControlVideoPipeline(
        components["vae"], components["text_encoder"], components["tokenizer"], unet,
        components["motion_control_adapter"], components["scheduler"],
    )  # fmt: skip
    reference = AnimateDiffPipeline(
        vae=components["vae"], text_encoder=components["text_encoder"], tokenizer=components["tokenizer"],
        unet=components["unet2d"], motion_adapter=components["motion_adapter"], scheduler=components["scheduler"],
    )  # fmt: skip
    for p in (ours, reference):
        p.set_progress_bar_config(disable=True)
    inputs = _inputs(motion_scale=0.0, first_frame_replacement=False)  # AnimateDiff has no first frame to keep
    expected = reference(
        prompt=inputs["prompt"], num_frames=F, height=S, width=S, num_inference_steps=2, guidance_scale=7.5,
        generator=torch.Generator().manual_seed(0), output_type="pt",
    ).frames  # fmt: skip
    torch.testing.assert_close(ours(**inputs).frames, expected, rtol=1e-4, atol=1e-5)


def test_diffusion_pipeline_from_pretrained_round_trip(pipe, baseline, tmp_path):
    pipe.save_pretrained(tmp_path)
    index = (tmp_path / "model_index.json").read_text()
    assert '"smoke_video.models.unet_motion_control"' in index
    assert '"smoke_video.models.motion_control_adapter"' in index
    expected = baseline
    for loaded in (
        DiffusionPipeline.from_pretrained(tmp_path, trust_remote_code=True),
        MotionControlVideoPipeline.from_pretrained(tmp_path),
    ):
        assert type(loaded) is MotionControlVideoPipeline
        loaded.set_progress_bar_config(disable=True)
        torch.testing.assert_close(_frames(loaded), expected, rtol=0, atol=0)


_NAN_IMAGE = torch.full((1, 3, S, S), float("nan"))


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"num_frames": 0}, r"num_frames: expected an integer in \[1, 32\], got 0"),
        ({"num_frames": 33}, r"num_frames: expected an integer in \[1, 32\], got 33"),
        ({"height": 30, "width": 32}, "multiples of 8"),
        ({"first_frame": torch.rand(1, 3, 36, 36)}, "multiples of 8"),  # default size: the first frame's
        ({"prompt": ["a", "b"], "first_frame": torch.rand(3, 3, S, S)}, "first_frame: expected one image or 2"),
        ({"prompt": ["a", "b"], "negative_prompt": ["x"]}, "negative_prompt: expected a string or a list of 2"),
        ({"prompt": 3}, "prompt: expected a string"),
        ({"prompt": []}, "prompt: expected a string"),
        ({"psi_images": torch.rand(1, 3, F + 1, S, S)}, r"psi_images: expected \(B, 3, F, H, W\)"),
        ({"psi_images": torch.rand(1, 4, F, S, S)}, "psi_images: expected a channel-first tensor"),
        ({"psi_images": torch.rand(2, 3, F, S, S)}, r"psi_images: expected \(B, 3, F, H, W\) with B in \{1, 1\}"),
        ({"psi_images": np.zeros((F, S, S, 4))}, "psi_images: expected a channel-last array"),
        ({"psi_images": "psi.png"}, "psi_images: expected a PIL image"),
        ({"psi_images": torch.rand(1, 3, F, S, S) * 3}, r"psi_images: expected float values in \[0, 1\]"),
        ({"first_frame": _NAN_IMAGE}, "first_frame: expected finite values, got NaN"),
        ({"psi_images": _NAN_IMAGE}, "psi_images: expected finite values, got NaN"),
        ({"latents": torch.zeros(1, 4, F, 8, 8)}, r"latents: expected shape \(1, 4, 4, 4, 4\)"),
        ({"output_type": "gif"}, "output_type: expected"),
        ({"num_inference_steps": 0}, r"num_inference_steps: expected an integer in \[1, 1000\], got 0"),
        ({"callback_on_step_end_tensor_inputs": ["noise"]}, "callback_on_step_end_tensor_inputs"),
        ({"generator": [torch.Generator()] * 2}, "generator: expected 1 generators"),
    ],
)
def test_bad_inputs_raise_value_error(pipe, overrides, match):
    with pytest.raises(ValueError, match=match):
        pipe(**_inputs(**overrides))


def test_a_sketch_condition_omcm_takes_gray_sketches(components):
    """The VidSketch-style baseline: a one-channel OMCM gets the sketch; tensor, array and RGB forms agree."""
    from smoke_video.models.motion_control_adapter import MotionControlAdapter
    from smoke_video.pipelines import presets

    kept = {k: v for k, v in components.items() if k not in ("unet2d", "motion_adapter")}
    torch.manual_seed(0)
    config = {**presets.tiny_config()["motion_control_adapter"], "in_channels": 1}
    kept["motion_control_adapter"] = MotionControlAdapter(**config, condition="sketch")
    pipe = MotionControlVideoPipeline(**kept)
    pipe.set_progress_bar_config(disable=True)
    sketch = (torch.rand(1, 1, S, S, generator=torch.Generator().manual_seed(5)) > 0.8).float()  # (B, 1, H, W)
    from_tensor = _frames(pipe, psi_images=sketch)
    from_array = _frames(pipe, psi_images=sketch[0, 0].numpy())  # (H, W) gray array
    from_rgb = _frames(pipe, psi_images=sketch.expand(-1, 3, -1, -1))
    torch.testing.assert_close(from_array, from_tensor)
    torch.testing.assert_close(from_rgb, from_tensor)
    assert (_frames(pipe, psi_images=1.0 - sketch) - from_tensor).abs().max() > 1e-4  # the sketch is the condition


def test_first_frame_replacement_keeps_frame_0_the_first_frames_latent(pipe):
    inputs = _inputs()
    latents = _frames(pipe, output_type="latent")  # replacement is the default
    image = pipe.prepare_first_frame(inputs["first_frame"], 1, S, S)
    expected = pipe.encode_first_frame(image, torch.device("cpu"), torch.float32)
    torch.testing.assert_close(latents[:, :, 0], expected)
    kept_free = _frames(pipe, output_type="latent", first_frame_replacement=False)
    assert not torch.allclose(kept_free[:, :, 0], expected, atol=1e-3)
    torch.testing.assert_close(kept_free[:, :, 1:], kept_free[:, :, 1:])  # deterministic


def test_noise_correlation_couples_the_initial_frames(pipe):
    from smoke_video.pipelines.latents import mixed_video_noise

    iid = pipe.prepare_latents(1, F, S, S, torch.float32, torch.device("cpu"), torch.Generator().manual_seed(3))
    same = mixed_video_noise(tuple(iid.shape), 0.0, torch.Generator().manual_seed(3))
    torch.testing.assert_close(iid, same)  # correlation 0: exactly the i.i.d. draw the pipeline always made
    big = mixed_video_noise((64, 4, 2, 8, 8), 0.8, torch.Generator().manual_seed(0))
    a, b = big[:, :, 0].flatten(), big[:, :, 1].flatten()
    assert float(torch.corrcoef(torch.stack([a, b]))[0, 1]) == pytest.approx(0.8, abs=0.03)
    assert float(big.std()) == pytest.approx(1.0, abs=0.03)
    coupled = _frames(pipe, output_type="np", noise_correlation=0.9)
    assert (
        np.abs(np.diff(coupled[0], axis=0)).mean() < np.abs(np.diff(_frames(pipe, output_type="np")[0], axis=0)).mean()
    )
    with pytest.raises(ValueError, match=r"noise_correlation: expected a number in \[0, 1\)"):
        _frames(pipe, noise_correlation=1.0)


def test_the_unets_sampling_noise_correlation_is_the_default(pipe):
    from smoke_video.models.unet_motion_control import default_noise_correlation

    trained = pipe.unet.config.noise_correlation
    assert default_noise_correlation(pipe.unet.config) == trained  # nothing recorded: the training value
    default = _frames(pipe, output_type="latent")
    try:
        pipe.unet.register_to_config(sampling_noise_correlation=0.7)
        assert default_noise_correlation(pipe.unet.config) == 0.7
        torch.testing.assert_close(
            _frames(pipe, output_type="latent"), _frames(pipe, output_type="latent", noise_correlation=0.7)
        )
        assert not torch.allclose(_frames(pipe, output_type="latent"), default)
        torch.testing.assert_close(_frames(pipe, output_type="latent", noise_correlation=trained), default)
    finally:
        pipe.unet.register_to_config(sampling_noise_correlation=None)


def test_an_advected_guide_needs_psi_and_follows_it(components):
    guided = _guided_pipe(components, first_frame_guide="advected", guide_frames_per_unit=1.0)
    with pytest.raises(ValueError, match="psi: expected the stream function"):
        guided(**_inputs())
    rows = torch.arange(S, dtype=torch.float32)[:, None].expand(S, S)
    psi = 2.0 * (S - rows)  # u = dψ/dy = 2: everything moves right by 2 px per frame
    moved = guided(**_inputs(psi=psi)).frames
    other = guided(**_inputs(psi=-psi)).frames
    still = guided(**_inputs(psi=psi, guide_scale=0.0)).frames
    assert not torch.allclose(moved, other) and not torch.allclose(moved, still)
    half = guided(**_inputs(psi=psi[::2, ::2] / 4)).frames  # the same flow given on a grid half as fine
    assert (half - moved).abs().mean() < (other - moved).abs().mean()
    with pytest.raises(ValueError, match="psi: expected the video's aspect ratio"):
        guided(**_inputs(psi=psi[:, :8]))


def _guided_pipe(components, **config) -> MotionControlVideoPipeline:
    from smoke_video.models.unet_motion_control import UNetMotionControlModel

    unet = UNetMotionControlModel.from_unet2d(components["unet2d"], components["motion_adapter"])
    unet.register_to_config(**config)
    torch.manual_seed(0)
    with torch.no_grad():
        unet.conv_in.weight.normal_(0, 0.1)  # make the first-frame channels matter
    guided = MotionControlVideoPipeline(
        components["vae"], components["text_encoder"], components["tokenizer"], unet,
        components["motion_control_adapter"], components["scheduler"],
    )  # fmt: skip
    guided.set_progress_bar_config(disable=True)
    return guided


def _uniform_psi(speed: float = 2.0) -> torch.Tensor:
    rows = torch.arange(S, dtype=torch.float32)[:, None].expand(S, S)
    return speed * (S - rows)  # u = dψ/dy = speed: everything moves right


def _guide_latents(guided: MotionControlVideoPipeline, psi: torch.Tensor) -> torch.Tensor:
    """The encoded guide (1, C, F, h, w) of `_inputs()`'s first frame along `psi`, as the pipeline builds it."""
    image = guided.prepare_first_frame(_inputs()["first_frame"], 1, S, S)
    frames = guided.guide_frames(image, guided.prepare_psi_field(psi, 1, S, S), F, 1.0)
    return encode_video_frames(guided.vae, frames)


def test_a_physics_guide_needs_psi_and_follows_it(components):
    guided = _guided_pipe(components, first_frame_guide="physics", physics_guide={"guidance": 1.0, "buoyancy": 0.0})
    with pytest.raises(ValueError, match="psi: expected the stream function"):
        guided(**_inputs())
    psi = _uniform_psi(0.5)
    moved = guided(**_inputs(psi=psi)).frames
    other = guided(**_inputs(psi=-psi)).frames
    still = guided(**_inputs(psi=psi, guide_scale=0.0)).frames
    assert not torch.allclose(moved, other) and not torch.allclose(moved, still)
    image = guided.prepare_first_frame(_inputs()["first_frame"], 1, S, S)
    frames = guided.guide_frames(image, guided.prepare_psi_field(psi, 1, S, S), F, 1.0)
    assert frames.shape == (1, F, 3, S, S) and torch.allclose(frames[:, 0], image * 2 - 1, atol=1e-6)


def test_strength_0_returns_the_guide_through_the_vae_and_below_1_runs_the_last_steps(components):
    guided = _guided_pipe(components, first_frame_guide="physics")
    psi = _uniform_psi(0.5)
    guide_latents = _guide_latents(guided, psi)
    latents = guided(**_inputs(psi=psi, strength=0.0, output_type="latent")).frames
    assert torch.allclose(latents, guide_latents, atol=1e-5)
    steps = []
    guided(
        **_inputs(
            psi=psi,
            num_inference_steps=10,
            strength=0.5,
            callback_on_step_end=lambda p, i, t, k: steps.append(int(t)) or k,
        )
    )
    assert len(steps) == 5 and max(steps) < 600  # the last half of a 10-step schedule over 1000 timesteps
    # The U-Net's recorded strength is the default; an explicit one wins; bad values are named.
    guided.unet.register_to_config(sampling_strength=0.0)
    assert torch.allclose(guided(**_inputs(psi=psi, output_type="latent")).frames, latents)
    guided.unet.register_to_config(sampling_strength=None)
    assert not torch.allclose(guided(**_inputs(psi=psi, output_type="latent")).frames, latents)
    for bad in (-0.1, 1.5, float("nan"), "0.5"):
        with pytest.raises(ValueError, match="strength: expected a number in \\[0, 1\\]"):
            guided(**_inputs(psi=psi, strength=bad))


def test_noise_warp_moves_the_initial_noise_with_psi(components):
    guided = _guided_pipe(components, first_frame_guide="physics", noise_correlation=0.9)
    psi = _uniform_psi(2.0)
    warped = guided(**_inputs(psi=psi, noise_warp=True, output_type="latent")).frames
    plain = guided(**_inputs(psi=psi, noise_warp=False, output_type="latent")).frames
    assert not torch.allclose(warped, plain)
    with pytest.raises(ValueError, match="noise_warp: expected True, False or None"):
        guided(**_inputs(psi=psi, noise_warp="yes"))
    static = _guided_pipe(components, noise_correlation=0.9)
    with pytest.raises(ValueError, match="psi: expected the stream function"):
        static(**_inputs(noise_warp=True))


def test_the_guide_residual_keeps_the_guides_pixels_where_sampling_leaves_them(components):
    guided = _guided_pipe(components, first_frame_guide="physics")
    psi = _uniform_psi(0.5)
    image = guided.prepare_first_frame(_inputs()["first_frame"], 1, S, S)
    frames = guided.guide_frames(image, guided.prepare_psi_field(psi, 1, S, S), F, 1.0)  # (1, F, 3, S, S)
    guide = ((frames[0] + 1) / 2).permute(0, 2, 3, 1).numpy()  # (F, S, S, 3) in [0, 1]
    exact = guided(**_inputs(psi=psi, strength=0.0, guide_residual=True, output_type="np")).frames[0]
    assert np.abs(exact - guide).max() < 1e-6  # strength 0: the guide itself, not its VAE round trip
    round_trip = guided(**_inputs(psi=psi, strength=0.0, guide_residual=False, output_type="np")).frames[0]
    assert np.abs(round_trip - guide).max() > 1e-3
    sampled = guided(**_inputs(psi=psi, strength=0.5, guide_residual=True, output_type="np")).frames[0]
    plain = guided(**_inputs(psi=psi, strength=0.5, guide_residual=False, output_type="np")).frames[0]
    assert np.abs(sampled[0] - guide[0]).max() < 1e-5  # frame 0 is the first frame exactly
    assert np.abs(sampled[1:] - guide[1:]).max() > 1e-3  # the sampler's change is added
    # what was added is the decoded change: the same as the plain output minus the guide's round trip
    assert np.abs((sampled - guide) - np.clip(plain - round_trip, -1, 1))[1:].mean() < 0.02
    guided.unet.register_to_config(guide_residual=True)  # the U-Net's recorded default
    default = guided(**_inputs(psi=psi, strength=0.0, output_type="np")).frames[0]
    assert np.abs(default - guide).max() < 1e-6
    with pytest.raises(ValueError, match="guide_residual: expected True, False or None"):
        guided(**_inputs(psi=psi, guide_residual="yes"))


def test_a_residual_u_net_samples_the_residual_and_gets_the_guide_added_back(components):
    guided = _guided_pipe(components, first_frame_guide="physics", residual_to_guide=True)
    psi = _uniform_psi(0.5)
    guide_latents = _guide_latents(guided, psi)
    # strength 0: no step, the zero residual -> exactly the guide's latents
    unchanged = guided(**_inputs(psi=psi, strength=0.0, output_type="latent")).frames
    assert torch.allclose(unchanged, guide_latents, atol=1e-6)
    # the loop denoises the residual (what the callback sees); the output is the guide's latents plus it
    seen = {}

    def keep(pipe, i, t, kwargs):
        seen["latents"], seen["steps"] = kwargs["latents"].clone(), pipe.num_timesteps
        return kwargs

    out = guided(**_inputs(psi=psi, strength=1.0, output_type="latent", callback_on_step_end=keep)).frames
    assert torch.allclose(out, guide_latents + seen["latents"], atol=1e-5)
    assert seen["steps"] == 2  # the call's denoising steps, as diffusers' pipelines report them to callbacks
    assert not torch.allclose(out, guide_latents, atol=1e-3)
    # frame 0's residual is pinned to zero with first_frame_replacement: frame 0 is the first frame's latent
    pinned = guided(**_inputs(psi=psi, strength=1.0, output_type="latent", first_frame_replacement=True)).frames
    assert torch.allclose(pinned[:, :, 0], guide_latents[:, :, 0], atol=1e-5)
    with pytest.raises(ValueError, match="residual_to_guide: expected a bool"):
        type(guided.unet)(residual_to_guide="yes")


def test_the_residual_scale_shrinks_the_sampled_residual_toward_the_guide(components):
    guided = _guided_pipe(components, first_frame_guide="physics", residual_to_guide=True)
    psi = _uniform_psi(0.5)
    guide_latents = _guide_latents(guided, psi)
    full = guided(**_inputs(psi=psi, strength=1.0, output_type="latent")).frames
    half = guided(**_inputs(psi=psi, strength=1.0, output_type="latent", residual_scale=0.5)).frames
    none = guided(**_inputs(psi=psi, strength=1.0, output_type="latent", residual_scale=0.0)).frames
    assert torch.allclose(half, guide_latents + 0.5 * (full - guide_latents), atol=1e-5)  # the same noise
    assert torch.allclose(none, guide_latents, atol=1e-6)
    guided.unet.register_to_config(sampling_residual_scale=0.5)  # the U-Net's recorded default
    assert torch.allclose(guided(**_inputs(psi=psi, strength=1.0, output_type="latent")).frames, half, atol=1e-6)
    for bad in (-0.1, 2.5, float("nan"), True, "1"):
        with pytest.raises(ValueError, match=r"residual_scale: expected a number in \[0, 2.0\], got"):
            guided(**_inputs(psi=psi, residual_scale=bad))
    with pytest.raises(ValueError, match=r"sampling_residual_scale: expected a number in \[0, 2.0\], got 3"):
        type(guided.unet)(residual_to_guide=True, sampling_residual_scale=3)
    with pytest.raises(ValueError, match="sampling_residual_scale: expected None for a U-Net with residual_to_guide"):
        type(guided.unet)(sampling_residual_scale=0.5)
    plain = _guided_pipe(components, first_frame_guide="physics")
    with pytest.raises(
        ValueError, match="residual_scale: expected None or 1 for a U-Net with residual_to_guide=False"
    ):
        plain(**_inputs(psi=psi, residual_scale=0.5))


def test_the_video_u_nets_recorded_step_count_is_the_default(components):
    guided = _guided_pipe(components, first_frame_guide="physics", residual_to_guide=True)
    psi, seen = _uniform_psi(0.5), []

    def count(pipe, i, t, kwargs):
        seen.append(pipe.num_timesteps)
        return kwargs

    inputs = {
        k: v for k, v in _inputs(psi=psi, strength=1.0, output_type="latent").items() if k != "num_inference_steps"
    }
    guided(**inputs, callback_on_step_end=count)
    assert seen[-1] == 25  # no recorded count: 25, diffusers' usual default
    guided.unet.register_to_config(sampling_num_inference_steps=1)
    seen.clear()
    guided(**inputs, callback_on_step_end=count)
    assert seen == [1]  # one step from t = T: an x0 model's mean
    guided(**inputs, num_inference_steps=3, callback_on_step_end=count)
    assert seen[-1] == 3  # a given count wins
    for bad in (0, 1.5, True, 1001):
        with pytest.raises(ValueError, match=r"sampling_num_inference_steps: expected an integer in \[1, 1000\]"):
            type(guided.unet)(sampling_num_inference_steps=bad)
