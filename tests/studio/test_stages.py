"""The stage runner: SmokeVideoPipeline's stages one by one, the same results as the combined call."""

import dataclasses

import numpy as np
import pytest
import torch

from smoke_video.studio.errors import StudioInputError
from smoke_video.studio.stages import STAGES, GenerationSettings, run_stages


@pytest.fixture(scope="module")
def pipe():
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    pipe = SmokeVideoPipeline.from_preset("tiny")
    pipe.set_progress_bar_config(disable=True)
    pipe.unet.register_to_config(sampling_num_inference_steps=2)  # the video's own steps, as a trained model records
    return pipe


@pytest.fixture(scope="module")
def sketch():
    image = np.zeros((64, 64), np.uint8)
    image[20:23, 8:56] = 255
    image[40:43, 8:56] = 255
    return image


SETTINGS = GenerationSettings(prompt="thick white smoke, black background", seed=3, num_frames=3, steps=2)


def test_stages_come_in_order_each_adding_its_output(pipe, sketch):
    results = list(run_stages(pipe, sketch, SETTINGS))
    assert [r.stage for r in results] == list(STAGES)
    psi, first, video = results
    assert psi.psi.shape == (64, 64) and psi.psi_image.shape == (64, 64, 3) and psi.first_frame is None
    assert first.first_frame.shape == (64, 64, 3) and first.frames is None
    assert video.frames.shape == (3, 64, 64, 3) and 0.0 <= video.frames.min() and video.frames.max() <= 1.0
    assert np.array_equal(first.psi, psi.psi) and np.array_equal(video.first_frame, first.first_frame)


@pytest.mark.parametrize("with_mask", [False, True])
def test_same_seed_same_results_as_the_combined_pipeline(pipe, sketch, with_mask):
    mask = None
    if with_mask:
        mask = np.zeros_like(sketch)
        mask[:, 32:] = 255
    *_, result = run_stages(pipe, sketch, SETTINGS, erase_mask=mask)
    expected = pipe(
        sketch,
        SETTINGS.prompt,
        erase_mask=mask,
        num_frames=SETTINGS.num_frames,
        sketch_num_inference_steps=SETTINGS.steps,  # the video: the model's own steps, as `generate`'s default
        guidance_scale=SETTINGS.guidance_scale,
        motion_scale=SETTINGS.motion_scale,
        generator=torch.Generator().manual_seed(SETTINGS.seed),
        output_type="np",
    )
    np.testing.assert_array_equal(result.psi, expected.psi[0])
    np.testing.assert_array_equal(result.masked_sketch, expected.masked_sketch[0])
    np.testing.assert_allclose(result.first_frame, expected.first_frame[0], atol=1e-6)
    np.testing.assert_allclose(result.frames, expected.frames[0], atol=1e-6)
    if with_mask:
        assert result.masked_sketch[:, 40:].max() == 0.0 and result.masked_sketch[:, :24].max() == 1.0


def test_another_seed_another_video(pipe, sketch):
    *_, a = run_stages(pipe, sketch, SETTINGS)
    *_, b = run_stages(pipe, sketch, dataclasses.replace(SETTINGS, seed=4))
    assert not np.allclose(a.frames, b.frames)


def test_every_step_is_reported(pipe, sketch):
    steps = {"psi": SETTINGS.steps, "first_frame": SETTINGS.steps, "video": 3}  # the video: the model's own
    pipe.unet.register_to_config(sampling_num_inference_steps=3)
    try:
        seen = []
        for result in run_stages(pipe, sketch, SETTINGS, on_step=lambda *step: seen.append(step)):
            n = steps[result.stage]
            assert seen[-1] == (result.stage, n, n)  # reported before its result
    finally:
        pipe.unet.register_to_config(sampling_num_inference_steps=2)
    assert seen == [(stage, i, steps[stage]) for stage in STAGES for i in range(1, steps[stage] + 1)]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"prompt": "  "}, "prompt: expected a text prompt"),
        ({"num_frames": 0}, r"number of frames: expected an integer in \[1, 32\], got 0"),
        ({"num_frames": 33}, r"number of frames: expected an integer in \[1, 32\], got 33"),
        ({"steps": 0}, "steps: expected an integer"),
        ({"seed": -1}, "seed: expected an integer"),
        ({"guidance_scale": float("nan")}, "guidance: expected a finite number"),
    ],
)
def test_bad_settings_are_refused_before_any_stage(pipe, sketch, change, message):
    with pytest.raises(StudioInputError, match=message):
        next(run_stages(pipe, sketch, dataclasses.replace(SETTINGS, **change)))


def test_pipeline_input_errors_pass_on_as_studio_errors(pipe, sketch):
    with pytest.raises(StudioInputError, match="empty sketch"):
        next(run_stages(pipe, np.zeros((64, 64), np.uint8), SETTINGS))
    with pytest.raises(StudioInputError, match="erase_mask: expected some strokes to remain"):
        next(run_stages(pipe, sketch, SETTINGS, erase_mask=np.full_like(sketch, 255)))
    with pytest.raises(StudioInputError, match="erase_mask: expected the sketch's size"):
        next(run_stages(pipe, sketch, SETTINGS, erase_mask=np.full((32, 32), 255, np.uint8)))


def test_settings_from_the_page_controls():
    settings = GenerationSettings.from_controls("smoke", "  ", 3.0, 8.0, 20, 7.5, 1)
    assert settings == GenerationSettings(prompt="smoke", seed=3, num_frames=8, steps=20, guidance_scale=7.5)
    assert GenerationSettings.from_controls(None, "blurry", 0, 1, 1, 0, 0).negative_prompt == "blurry"
    with pytest.raises(StudioInputError, match="seed: expected a number, got None"):
        GenerationSettings.from_controls("smoke", None, None, 8, 20, 7.5, 1)  # an emptied number field
    with pytest.raises(StudioInputError, match="number of frames: expected an integer, got 2.5"):
        GenerationSettings.from_controls("smoke", None, 0, 2.5, 20, 7.5, 1)


def test_the_style_controls_reach_the_pipeline(tiny_styled_model, sketch):
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    styled_pipe = SmokeVideoPipeline.from_pretrained(tiny_styled_model)
    styled_pipe.set_progress_bar_config(disable=True)
    settings = GenerationSettings.from_controls("smoke", None, 3, 3, 2, 1.0, 1.0, "tiny", 0.5, 1.0)
    assert (settings.style, settings.style_strength, settings.style_scale) == ("tiny", 0.5, 1.0)
    assert GenerationSettings.from_controls("smoke", None, 3, 3, 2, 1.0, 1.0, "none", 0.5, 1.0).style is None
    first = [r for r in run_stages(styled_pipe, sketch, settings) if r.stage == "first_frame"][0]
    assert first.styled_first_frame is not None and first.styled_first_frame.shape == first.first_frame.shape
    assert np.abs(first.styled_first_frame - first.first_frame).max() > 1e-3
    with pytest.raises(StudioInputError, match=r"style strength: expected a number in \(0, 1\], got 0.0"):
        next(run_stages(styled_pipe, sketch, dataclasses.replace(settings, style_strength=0.0)))
    with pytest.raises(StudioInputError, match="style: expected one of the model's styles"):
        next(run_stages(styled_pipe, sketch, dataclasses.replace(settings, style="nope")))
