"""Autoencoders, the conditional LDM U-Net (its loss: tests/train/test_objectives.py), and the sketch->ψ / masked sketch->first frame pipelines."""

import json

import numpy as np
import PIL.Image
import pytest
import torch
from diffusers import AutoencoderKL, DDIMScheduler, DDPMScheduler, DiffusionPipeline, UNet2DModel
from transformers import CLIPTextConfig, CLIPTextModelWithProjection

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines.latents import concat_condition
from smoke_video.pipelines.pipeline_sketch_ldm import (
    SketchConditionedLDMPipeline,
    SketchToFirstFramePipeline,
    SketchToStreamPipeline,
)
from smoke_video.psi_image import psi_to_condition_rgb
from smoke_video.text import build_offline_clip_tokenizer


PROMPT = "thick red smoke, white background"


def vae_kwargs(channels: int) -> dict:
    return {
        "in_channels": channels,
        "out_channels": channels,
        "block_out_channels": (8, 8),
        "down_block_types": ("DownEncoderBlock2D",) * 2,
        "up_block_types": ("UpDecoderBlock2D",) * 2,
        "latent_channels": 2,
        "norm_num_groups": 2,
        "sample_size": 16,
    }


def get_dummy_components(target: str = "psi") -> dict:
    """Tiny random components, `torch.manual_seed(0)` before each (diffusers' `get_dummy_components`)."""
    torch.manual_seed(0)
    cond_vae = AutoencoderKL(**vae_kwargs(1))
    torch.manual_seed(0)
    if target == "psi":
        vae = StreamFunctionAutoencoderKL(**vae_kwargs(1), psi_scale=2.5)
    else:
        vae = AutoencoderKL(**vae_kwargs(3))
    torch.manual_seed(0)
    unet = UNet2DModel(
        sample_size=8,
        in_channels=4,
        out_channels=2,
        block_out_channels=(8, 8),
        layers_per_block=1,
        norm_num_groups=2,
        down_block_types=("DownBlock2D", "AttnDownBlock2D"),
        up_block_types=("AttnUpBlock2D", "UpBlock2D"),
        attention_head_dim=4,
        class_embed_type=None if target == "psi" else "identity",  # the first frame takes the prompt embedding
    )
    scheduler = DDIMScheduler(beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012, clip_sample=False)
    components = {"cond_vae": cond_vae, "vae": vae, "unet": unet, "scheduler": scheduler}
    if target != "psi":
        tokenizer = build_offline_clip_tokenizer(model_max_length=16)
        torch.manual_seed(0)
        text_encoder = CLIPTextModelWithProjection(
            CLIPTextConfig(
                vocab_size=len(tokenizer), hidden_size=16, intermediate_size=24, num_hidden_layers=1,
                num_attention_heads=2, max_position_embeddings=16, projection_dim=32,  # = 4 x block_out_channels[0]
                bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id,
                pad_token_id=tokenizer.pad_token_id,
            )
        )  # fmt: skip
        components.update(text_encoder=text_encoder, tokenizer=tokenizer)
    return components


def stream_pipe() -> SketchToStreamPipeline:
    pipe = SketchToStreamPipeline(**get_dummy_components("psi"))
    pipe.set_progress_bar_config(disable=True)
    return pipe


def frame_pipe() -> SketchToFirstFramePipeline:
    pipe = SketchToFirstFramePipeline(**get_dummy_components("frame"))
    pipe.set_progress_bar_config(disable=True)
    return pipe


def sketch(kind: str = "cross") -> np.ndarray:
    a = np.zeros((16, 16), np.uint8)
    if kind == "cross":
        a[7:9, 2:14] = 255
        a[2:14, 7:9] = 255
    else:
        a[2:4, 2:14] = 255
    return a


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---- models --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("target", ["psi", "frame"])
def test_autoencoders_forward_backward_and_round_trip(target, tmp_path):
    components = get_dummy_components(target)
    for name in ("cond_vae", "vae"):
        model = components[name]
        x = torch.randn(2, model.config.in_channels, 16, 16)
        out = model(x).sample
        assert out.shape == x.shape
        out.mean().backward()
        assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
        model.save_pretrained(tmp_path / name)
        reloaded = type(model).from_pretrained(tmp_path / name)
        assert type(reloaded) is type(model)
        with torch.no_grad():
            assert torch.equal(reloaded(x).sample, model(x).sample)


def test_stream_autoencoder_keeps_psi_scale(tmp_path):
    vae = get_dummy_components("psi")["vae"]
    psi = torch.randn(1, 1, 16, 16) * 3.0
    assert torch.allclose(vae.denormalize_psi(vae.normalize_psi(psi)), psi)
    assert torch.allclose(vae.normalize_psi(psi), psi / 2.5)
    vae.save_pretrained(tmp_path)
    assert StreamFunctionAutoencoderKL.from_pretrained(tmp_path).config.psi_scale == 2.5
    with pytest.raises(ValueError, match="psi_scale > 0"):
        StreamFunctionAutoencoderKL(**vae_kwargs(1), psi_scale=0.0)


def test_conditional_unet_round_trip_and_concat_condition(tmp_path):
    unet = get_dummy_components("psi")["unet"]
    latents, cond = torch.randn(2, 2, 8, 8), torch.randn(2, 2, 8, 8)
    unet.save_pretrained(tmp_path)
    x = concat_condition(latents, cond)
    assert x.shape == (2, 4, 8, 8) and torch.equal(x[:, 2:], cond)
    with torch.no_grad():
        assert torch.allclose(UNet2DModel.from_pretrained(tmp_path)(x, 10).sample, unet(x, 10).sample, atol=1e-6)
    with pytest.raises(ValueError, match="same batch and spatial size"):
        concat_condition(torch.randn(1, 2, 8, 8), torch.randn(1, 2, 4, 4))


# ---- pipelines -----------------------------------------------------------------------------------------------


def test_stream_pipeline_end_to_end_all_output_types():
    pipe = stream_pipe()
    np_out = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="np")
    assert np_out.psi.shape == (1, 16, 16) and np_out.psi.dtype == np.float32
    assert np_out.psi_image.shape == (1, 16, 16, 3) and 0.0 <= np_out.psi_image.min() <= np_out.psi_image.max() <= 1.0
    pt = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="pt")
    assert pt.psi.shape == (1, 1, 16, 16) and pt.psi_image.shape == (1, 3, 16, 16)
    assert np.allclose(pt.psi[:, 0].numpy(), np_out.psi)
    pil = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="pil")
    assert isinstance(pil.psi_image[0], PIL.Image.Image) and pil.psi_image[0].mode == "RGB"
    latent = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="latent")
    # ψ is physical; latents go to their own field, never into psi
    assert latent.latents.shape == (1, 2, 8, 8) and latent.psi is None and latent.psi_image is None


def test_stream_pipeline_returns_physical_psi():
    """ψ = decoded sample x psi_scale: doubling psi_scale doubles ψ and leaves the colour map unchanged."""
    pipe = stream_pipe()
    a = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="np")
    pipe.vae.register_to_config(psi_scale=5.0)
    b = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="np")
    assert np.allclose(b.psi, 2.0 * a.psi, rtol=1e-5, atol=1e-6)
    assert np.allclose(a.psi_image, b.psi_image, atol=1.5 / 255)
    # the OMCM's one rule, shared with the dataset reader: the colour map of ψ by its own max |ψ|
    np.testing.assert_array_equal(np.round(a.psi_image * 255).astype(np.uint8), psi_to_condition_rgb(a.psi))


def test_first_frame_pipeline_end_to_end():
    out = frame_pipe()(sketch(), PROMPT, num_inference_steps=2, generator=gen(), output_type="pt")
    assert out.images.shape == (1, 3, 16, 16) and 0.0 <= float(out.images.min()) <= float(out.images.max()) <= 1.0
    pil = frame_pipe()([sketch(), sketch("line")], PROMPT, num_inference_steps=2, generator=gen(), output_type="pil")
    assert len(pil.images) == 2 and pil.images[0].size == (16, 16)


def test_same_generator_same_output_and_seed_matters():
    pipe = frame_pipe()
    a = pipe(sketch(), PROMPT, num_inference_steps=2, generator=gen(0), output_type="pt").images
    b = pipe(sketch(), PROMPT, num_inference_steps=2, generator=gen(0), output_type="pt").images
    c = pipe(sketch(), PROMPT, num_inference_steps=2, generator=gen(1), output_type="pt").images
    assert torch.equal(a, b) and (a - c).abs().max() > 1e-4


def _prompt_kwargs(pipe) -> dict:
    return {"prompt": PROMPT} if isinstance(pipe, SketchToFirstFramePipeline) else {}


@pytest.mark.parametrize("make", [stream_pipe, frame_pipe])
def test_the_sketch_condition_changes_the_output(make):
    pipe = make()
    field = "psi" if isinstance(pipe, SketchToStreamPipeline) else "images"
    kwargs = {"num_inference_steps": 2, "output_type": "pt", **_prompt_kwargs(pipe)}
    a = getattr(pipe(sketch("cross"), generator=gen(), **kwargs), field)
    b = getattr(pipe(sketch("line"), generator=gen(), **kwargs), field)
    assert (a - b).abs().mean() > 1e-4 * a.abs().mean()
    assert (a - b).abs().max() > 1e-4


def test_callback_and_latents_and_other_scheduler():
    pipe = stream_pipe()
    seen = []

    def callback(p, i, t, tensors):
        seen.append(int(t))
        return {"latents": tensors["latents"] * 0.0}

    out = pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="latent", callback_on_step_end=callback)
    assert len(seen) == 2 and seen[0] > seen[1] and float(out.latents.abs().max()) == 0.0
    latents = torch.randn(1, 2, 8, 8, generator=gen(3))
    a = pipe(sketch(), num_inference_steps=2, latents=latents, output_type="pt").psi
    b = pipe(sketch(), num_inference_steps=2, latents=latents, output_type="pt").psi
    assert torch.equal(a, b)
    pipe.scheduler = DDPMScheduler.from_config(pipe.scheduler.config)
    assert pipe(sketch(), num_inference_steps=2, generator=gen(), output_type="np").psi.shape == (1, 16, 16)


@pytest.mark.parametrize(
    "cls, make", [(SketchToStreamPipeline, stream_pipe), (SketchToFirstFramePipeline, frame_pipe)]
)
def test_save_and_load_round_trips(cls, make, tmp_path):
    pipe = make()
    kwargs = {"num_inference_steps": 2, "output_type": "np", **_prompt_kwargs(pipe)}
    expected = pipe(sketch(), generator=gen(), **kwargs).to_tuple()[0]
    pipe.save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="trust_remote_code"):  # diffusers runs the folder's import shim only then
        DiffusionPipeline.from_pretrained(tmp_path)
    for loaded in (cls.from_pretrained(tmp_path), DiffusionPipeline.from_pretrained(tmp_path, trust_remote_code=True)):
        assert type(loaded) is cls
        loaded.set_progress_bar_config(disable=True)
        for name, module in pipe.components.items():  # the round trip itself: every weight bit for bit
            if isinstance(module, torch.nn.Module):
                mine, theirs = module.state_dict(), loaded.components[name].state_dict()
                assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine), name
        got = loaded(sketch(), generator=gen(), **kwargs).to_tuple()[0]
        # the same weights in other memory: on some CPUs (seen on an AMD EPYC VM) a float sum's last bit depends on
        # the buffers' alignment, so the outputs agree to float32 rounding, not bit for bit
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)
    if cls is SketchToStreamPipeline:
        assert isinstance(cls.from_pretrained(tmp_path).vae, StreamFunctionAutoencoderKL)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"height": 18, "width": 16}, "divisible by 4"),
        ({"height": 0}, "expected positive integer"),
        ({"num_inference_steps": 0}, "num_inference_steps >= 1"),
        ({"output_type": "jpeg"}, "output_type"),
        ({"latents": torch.randn(1, 3, 8, 8)}, "expected latents"),
        ({"callback_on_step_end_tensor_inputs": ["noise"]}, "callback_on_step_end_tensor_inputs"),
        ({"generator": [gen(), gen()]}, "expected 1 generators"),
    ],
)
def test_bad_call_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        stream_pipe()(sketch(), num_inference_steps=kwargs.pop("num_inference_steps", 2), **kwargs)


def test_bad_sketch_and_mismatched_components():
    with pytest.raises(ValueError, match="empty sketch"):
        stream_pipe()(np.zeros((16, 16), np.uint8), num_inference_steps=2)
    components = get_dummy_components("psi")
    torch.manual_seed(0)
    components["unet"] = UNet2DModel(
        sample_size=8, in_channels=3, out_channels=2, block_out_channels=(8, 8), norm_num_groups=2, layers_per_block=1,
        down_block_types=("DownBlock2D", "DownBlock2D"), up_block_types=("UpBlock2D", "UpBlock2D"),
    )  # fmt: skip
    with pytest.raises(ValueError, match="in_channels"):
        SketchConditionedLDMPipeline(**components)(sketch(), num_inference_steps=2)


# ---- the first frame follows the prompt ------------------------------------------------------------------------


def test_the_prompt_changes_the_first_frame_and_embeds_are_the_same_call():
    pipe = frame_pipe()
    kwargs = {"num_inference_steps": 2, "output_type": "pt"}
    red = pipe(sketch(), PROMPT, generator=gen(), **kwargs).images
    blue = pipe(sketch(), "thin blue smoke, black background", generator=gen(), **kwargs).images
    assert (red - blue).abs().mean() > 1e-3 * red.abs().mean() and (red - blue).abs().max() > 1e-4
    embeds, negative = pipe.encode_prompt(PROMPT, 1, torch.device("cpu"), do_classifier_free_guidance=True)
    assert embeds.shape == negative.shape == (1, 32) and not torch.equal(embeds, negative)  # negative = ""
    again = pipe(sketch(), prompt_embeds=embeds, generator=gen(), **kwargs).images
    assert torch.equal(again, red)
    # One prompt for a batch of sketches = that prompt for each.
    pair = pipe([sketch(), sketch()], [PROMPT, "thin blue smoke, black background"], generator=gen(), **kwargs)
    assert (pair.images[0] - pair.images[1]).abs().max() > 1e-4


def test_classifier_free_guidance_extrapolates_from_the_empty_prompt():
    pipe = frame_pipe()
    latents = torch.randn(1, 2, 8, 8, generator=gen(5))
    kwargs = {"num_inference_steps": 1, "output_type": "latent", "latents": latents}
    plain = pipe(sketch(), PROMPT, **kwargs).images
    empty = pipe(sketch(), "", **kwargs).images
    assert torch.allclose(pipe(sketch(), PROMPT, guidance_scale=1.0, negative_prompt="x", **kwargs).images, plain)
    guided = pipe(sketch(), PROMPT, guidance_scale=3.0, **kwargs).images
    # One DDIM step is affine in the model output: guided = empty + 3 (plain - empty).
    assert torch.allclose(guided, empty + 3.0 * (plain - empty), atol=1e-5)


# (pipeline class, dummy components, call arguments after the sketch, the output field, a recorded guidance)
RECORDED = [
    (SketchToFirstFramePipeline, "frame", (PROMPT,), "images", 3.0),
    (SketchToStreamPipeline, "psi", (), "latents", 2.0),
]


@pytest.mark.parametrize("cls, target, prompt, field, value", RECORDED)
def test_the_recorded_sampling_guidance_is_the_default_and_travels_with_the_folder(
    tmp_path, cls, target, prompt, field, value
):
    """`sampling_guidance_scale` (model_index.json) is what a call without `guidance_scale` uses."""
    components = get_dummy_components(target)
    pipe = cls(**components, sampling_guidance_scale=value)
    pipe.set_progress_bar_config(disable=True)
    latents = torch.randn(1, 2, 8, 8, generator=gen(5))
    kwargs = {"num_inference_steps": 1, "output_type": "latent", "latents": latents}
    default = getattr(pipe(sketch(), *prompt, **kwargs), field)
    assert torch.equal(default, getattr(pipe(sketch(), *prompt, guidance_scale=value, **kwargs), field))
    assert not torch.allclose(default, getattr(pipe(sketch(), *prompt, guidance_scale=1.0, **kwargs), field))
    pipe.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "model_index.json").read_text())["sampling_guidance_scale"] == value
    assert cls.from_pretrained(tmp_path).config.sampling_guidance_scale == value
    assert cls(**get_dummy_components(target)).config.sampling_guidance_scale == 1.0  # untold: no guidance
    for bad in (-1.0, float("nan"), "2"):
        with pytest.raises(ValueError, match="sampling_guidance_scale: expected a finite number >= 0"):
            cls(**components, sampling_guidance_scale=bad)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({}, "prompt / prompt_embeds: expected exactly one of them, got neither"),
        ({"prompt": PROMPT, "prompt_embeds": torch.zeros(1, 32)}, "got both"),
        ({"prompt": [PROMPT] * 3}, "expected 1 or 2 prompts"),
        ({"prompt_embeds": torch.zeros(1, 7)}, r"prompt_embeds: expected \(B, 32\)"),
        ({"prompt": PROMPT, "negative_prompt": "", "negative_prompt_embeds": torch.zeros(1, 32)}, "at most one"),
        ({"prompt": PROMPT, "guidance_scale": -1.0}, "guidance_scale"),
        ({"prompt": 3}, "prompt: expected a string or a list of strings"),
    ],
)
def test_bad_prompt_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        frame_pipe()([sketch(), sketch("line")], num_inference_steps=1, **kwargs)


def test_a_unet_without_the_prompt_input_is_refused():
    components = get_dummy_components("frame")
    torch.manual_seed(0)
    components["unet"] = UNet2DModel(**{**components["unet"].config, "class_embed_type": None})
    with pytest.raises(ValueError, match="class_embed_type: expected 'identity'"):
        SketchToFirstFramePipeline(**components)(sketch(), PROMPT, num_inference_steps=1)


def test_the_recorded_sampling_steps_are_the_default_and_travel_with_the_folder(tmp_path):
    """`sampling_num_inference_steps` (model_index.json) is how many steps a call without `num_inference_steps` takes."""
    components = get_dummy_components("frame")
    pipe = SketchToFirstFramePipeline(**components, sampling_num_inference_steps=3)
    pipe.set_progress_bar_config(disable=True)
    seen = []

    def count(p, i, t, kw):
        seen.append(int(t))
        return kw

    pipe(sketch(), PROMPT, output_type="latent", generator=gen(), callback_on_step_end=count)
    assert len(seen) == 3
    seen.clear()
    pipe(sketch(), PROMPT, num_inference_steps=2, output_type="latent", generator=gen(), callback_on_step_end=count)
    assert len(seen) == 2  # a call that names its steps wins
    pipe.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "model_index.json").read_text())["sampling_num_inference_steps"] == 3
    assert SketchToFirstFramePipeline.from_pretrained(tmp_path).config.sampling_num_inference_steps == 3
    untold = frame_pipe()
    seen.clear()
    untold(sketch(), PROMPT, output_type="latent", generator=gen(), callback_on_step_end=count)
    assert untold.config.sampling_num_inference_steps is None and len(seen) == 50  # the call's old default
    for bad in (0, 2.5, True, "3"):
        with pytest.raises(ValueError, match="sampling_num_inference_steps: expected None or an integer >= 1"):
            SketchToFirstFramePipeline(**components, sampling_num_inference_steps=bad)


def test_sketch_guidance_extrapolates_from_the_blank_sketch():
    """ψ's sketch guidance: ε̂(blank) + w (ε̂(sketch) − ε̂(blank)), the blank encoded as any sketch is."""
    pipe = stream_pipe()
    latents = torch.randn(1, 2, 8, 8, generator=gen(5))
    kwargs = {"num_inference_steps": 1, "output_type": "latent", "latents": latents}
    plain = pipe(sketch(), **kwargs).latents
    blank = pipe(cond_latents=pipe.encode_condition(torch.zeros(1, 1, 16, 16)), **kwargs).latents  # no strokes
    assert not torch.allclose(plain, blank)
    assert torch.equal(pipe(sketch(), guidance_scale=1.0, **kwargs).latents, plain)  # 1 = none, one U-Net pass
    guided = pipe(sketch(), guidance_scale=3.0, **kwargs).latents
    # One DDIM step is affine in the model output: guided = blank + 3 (plain - blank).
    assert torch.allclose(guided, blank + 3.0 * (plain - blank), atol=1e-5)
    # Given encoded, the blank condition has the encoded latents' size and batch.
    cond = pipe.encode_condition(torch.ones(2, 1, 16, 16))
    assert torch.equal(pipe.blank_condition(cond)[1], pipe.encode_condition(torch.zeros(1, 1, 16, 16))[0])
    with pytest.raises(ValueError, match="guidance_scale: expected a finite number >= 0"):
        pipe(sketch(), guidance_scale=float("nan"), **kwargs)
