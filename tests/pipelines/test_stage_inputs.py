"""The combined pipeline processes its input once: stage views built once, stages take prepared conditions."""

import dataclasses
import typing
from unittest import mock

import numpy as np
import PIL.Image
import pytest
import torch

from smoke_video.pipelines import pipeline_sketch_conditioned_ldm, sketch_input
from smoke_video.pipelines.components import build_stage_components
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline, SmokeVideoPipelineOutput
from smoke_video.pipelines.sketch_input import load_sketch
from smoke_video.psi_image import psi_to_rgb as psi_to_rgb_numpy
from smoke_video.psi_image_torch import psi_to_rgb


SIZE = {"height": 32, "width": 32, "num_frames": 2, "num_inference_steps": 2, "guidance_scale": 1.0}


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def sketch() -> np.ndarray:
    a = np.full((40, 60), 255, np.uint8)  # black on white: polarity and letterboxing apply on the way in
    a[10:13, 5:55] = 0
    a[5:35, 28:31] = 0
    return a


@pytest.fixture(scope="module")
def pipe() -> SmokeVideoPipeline:
    pipe = SmokeVideoPipeline.from_preset("tiny")
    pipe.set_progress_bar_config(disable=True)
    return pipe


def test_stage_views_are_built_once_and_follow_replaced_components(pipe):
    assert pipe.video_pipeline is pipe.video_pipeline and pipe.stream_pipeline.unet is pipe.psi_unet
    assert pipe.video_pipeline._progress_bar_config["disable"] is True  # the combined config reaches the stages
    other = SmokeVideoPipeline.from_preset("tiny", seed=1)
    old_view = other.stream_pipeline
    other.psi_unet = pipe.psi_unet
    assert other.stream_pipeline is not old_view and other.stream_pipeline.unet is pipe.psi_unet
    assert other.video_pipeline.unet is other.unet  # other stages untouched


def test_the_sketch_is_read_and_normalised_once_per_call(pipe, tmp_path):
    path = tmp_path / "sketch.png"
    PIL.Image.fromarray(sketch()).save(path)
    mask = np.zeros((40, 60), np.uint8)
    mask[:, 30:] = 255
    reads = mock.Mock(wraps=sketch_input._split_images)
    normalise = mock.Mock(wraps=sketch_input.normalize_sketch)
    with (
        mock.patch.object(sketch_input, "_split_images", reads),
        mock.patch.object(sketch_input, "normalize_sketch", normalise),
        mock.patch.object(  # both sketch stages read a sketch only in the base call
            pipeline_sketch_conditioned_ldm, "load_sketch", side_effect=AssertionError("a stage re-read the sketch")
        ),
    ):
        out = pipe(str(path), "white smoke", erase_mask=mask, generator=gen(), output_type="pt", **SIZE)
    assert [call.args[1] for call in reads.call_args_list] == ["sketch", "erase_mask"]  # each input read once
    assert normalise.call_count == 1  # polarity and contrast guessed once, on the user's image
    assert out.frames.shape == (1, 2, 3, 32, 32)


def test_ldm_stages_accept_encoded_conditions(pipe):
    stage = pipe.stream_pipeline
    normalised = load_sketch(sketch(), 32, 32)
    cond_latents = stage.encode_condition(normalised)
    raw = stage(sketch(), height=32, width=32, num_inference_steps=2, generator=gen(), output_type="pt")
    encoded = stage(cond_latents=cond_latents, num_inference_steps=2, generator=gen(), output_type="pt")
    assert torch.equal(raw.psi, encoded.psi) and encoded.psi.shape == (1, 1, 32, 32)  # size from the latents
    with pytest.raises(ValueError, match="exactly one of them, got both"):
        stage(sketch(), cond_latents=cond_latents, num_inference_steps=2)
    with pytest.raises(ValueError, match="exactly one of them, got neither"):
        stage(num_inference_steps=2)
    with pytest.raises(ValueError, match=r"cond_latents: expected \(B, 4, 8, 8\), got \(1, 4, 4, 4\)"):
        stage(cond_latents=cond_latents, height=64, width=64, num_inference_steps=2)
    latent = stage(cond_latents=cond_latents, num_inference_steps=2, generator=gen(), output_type="latent")
    assert latent.psi is None and latent.latents.shape == (1, 4, 4, 4)  # ψ never holds latents


def test_video_stage_accepts_prompt_embeds():
    video = MotionControlVideoPipeline(**build_stage_components("video", "tiny"))
    video.set_progress_bar_config(disable=True)
    g = gen(5)
    first, psi = torch.rand(1, 3, 32, 32, generator=g), torch.rand(1, 3, 32, 32, generator=g)
    common = {"num_frames": 2, "num_inference_steps": 2, "guidance_scale": 3.0, "output_type": "pt"}
    by_text = video("white smoke", first, psi, negative_prompt="dark", generator=gen(), **common).frames
    embeds, negative = video.encode_prompt("white smoke", torch.device("cpu"), True, "dark")
    by_embeds = video(
        None, first, psi, prompt_embeds=embeds, negative_prompt_embeds=negative, generator=gen(), **common
    ).frames
    assert torch.equal(by_text, by_embeds)
    with pytest.raises(ValueError, match="prompt / prompt_embeds: expected exactly one"):
        video("white smoke", first, psi, prompt_embeds=embeds, **common)
    with pytest.raises(ValueError, match="negative_prompt_embeds: expected prompt_embeds' shape"):
        video(None, first, psi, prompt_embeds=embeds, negative_prompt_embeds=negative[:, :3], **common)
    assert video.check_inputs("a", None, 2, 32, 32, 2, "pt", None, ["latents"]) is None  # no batch size
    # One ψ image for every frame stays one image (B, 3, H, W); the adapter repeats its features.
    assert video.prepare_psi_images(psi, 1, 2, 32, 32, torch.device("cpu")).shape == (1, 3, 32, 32)
    assert video.prepare_psi_images(psi[:, :, None].expand(-1, -1, 2, -1, -1), 1, 2, 32, 32, "cpu").ndim == 5


def test_psi_colormap_in_torch_equals_the_numpy_reference():
    g = gen(2)
    psi = torch.randn(3, 1, 24, 20, generator=g) * torch.tensor([0.01, 3.0, 200.0]).view(3, 1, 1, 1)
    psi[2] = 0.0  # an all-zero field maps to the middle colour, as in NumPy
    expected = torch.stack(
        [torch.from_numpy(psi_to_rgb_numpy(p[0].numpy())).permute(2, 0, 1).float() / 255.0 for p in psi]
    )
    assert torch.equal(psi_to_rgb(psi), expected)
    with pytest.raises(ValueError, match="finite"):
        psi_to_rgb(torch.full((1, 1, 2, 2), float("nan")))
    with pytest.raises(ValueError, match=r"expected a stream function batch \(B, 1, H, W\)"):
        psi_to_rgb(torch.zeros(2, 2))


def test_outputs_are_typed_and_intermediates_follow_the_output_type(pipe):
    hints = typing.get_type_hints(SmokeVideoPipelineOutput)
    assert all(hints[f.name] is not typing.Any for f in dataclasses.fields(SmokeVideoPipelineOutput))
    latent = pipe(sketch(), "white smoke", generator=gen(), output_type="latent", **SIZE)
    assert latent.frames.shape == (1, 4, 2, 4, 4) and latent.psi.shape == (1, 1, 32, 32)  # ψ stays physical
    assert latent.first_frame.shape == (1, 3, 32, 32) and latent.psi_image.shape == (1, 3, 32, 32)
    pil = pipe(sketch(), "white smoke", generator=gen(), output_type="pil", **SIZE)
    assert isinstance(pil.first_frame[0], PIL.Image.Image) and pil.first_frame[0].size == (32, 32)
    expected = np.round(latent.first_frame[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    assert np.array_equal(np.asarray(pil.first_frame[0]), expected)
