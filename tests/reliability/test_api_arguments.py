"""SmokeVideoPipeline's and MotionControlVideoPipeline's arguments, each checked under its own name before any work, and a call that would
never finish refused at once with the size that would."""

import time

import cv2
import numpy as np
import pytest
import torch

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline


@pytest.fixture(scope="module")
def pipe():
    p = SmokeVideoPipeline.from_preset("tiny")
    p.set_progress_bar_config(disable=True)
    return p


def _sketch() -> np.ndarray:
    image = np.full((48, 64), 255, np.uint8)
    cv2.polylines(image, [np.array([[4, 42], [21, 8], [42, 24], [60, 6]], np.int32)], False, 0, 2, cv2.LINE_AA)
    return image


# (argument, bad value): the error must start with the argument's own name
CASES = [
    ("sketch_num_inference_steps", 0),  # was silently replaced by num_inference_steps
    ("sketch_num_inference_steps", "3"),
    ("sketch_num_inference_steps", 10**6),
    ("num_inference_steps", 2.0),
    ("num_inference_steps", 0),  # None: the video U-Net's recorded steps
    ("first_frame_num_inference_steps", 10**6),
    ("first_frame_guidance_scale", float("nan")),
    ("psi_guidance_scale", "2"),
    ("guidance_scale", True),
    ("guide_scale", float("nan")),
    ("noise_correlation", 2.0),
    ("first_frame_replacement", "no"),
    ("return_dict", "yes"),
    ("latents", [1, 2]),
    ("latents", torch.full((1, 4, 2, 8, 8), float("nan"))),
    ("callback_on_step_end", 5),
    ("callback_on_step_end_tensor_inputs", "latents"),
    ("negative_prompt", 5),
    ("height", 64.0),
    ("width", -64),
    ("motion_control_timestep_threshold", "5"),
    ("motion_scale", "1"),
    ("num_frames", True),
    ("prompt", None),
    ("prompt", [5]),
    ("residual_scale", float("nan")),
    ("residual_scale", 0.5),  # the tiny preset's U-Net samples the video, not a residual to scale
]


@pytest.mark.parametrize("name, value", [pytest.param(n, v, id=f"{n}={v!r:.20}") for n, v in CASES])
def test_each_argument_is_checked_under_its_own_name(pipe, name, value):
    args = {"num_frames": 2, "num_inference_steps": 1, "output_type": "np", "prompt": "white smoke", name: value}
    prompt = args.pop("prompt")
    with pytest.raises(ValueError) as info:
        pipe(_sketch(), prompt, **args)
    message = str(info.value)
    assert message.startswith(f"{name}: expected"), message


@pytest.mark.parametrize("size", [2048, 4096])
def test_a_size_that_would_never_finish_is_refused_at_once(pipe, size, monkeypatch):
    from smoke_video.pipelines import sketch_input

    letterboxed = []
    monkeypatch.setattr(sketch_input, "letterbox", lambda *a: letterboxed.append(a) or None)
    start = time.monotonic()
    with pytest.raises(ValueError) as info:
        pipe(_sketch(), "white smoke", height=size, width=size, num_frames=16, output_type="np")
    message = str(info.value)
    assert time.monotonic() - start < 10 and not letterboxed  # before the sketch is letterboxed
    assert message.startswith("height/width: expected") and "fits" in message, message


VIDEO_CASES = [
    ("num_frames", True),
    ("num_inference_steps", True),
    ("height", "32"),
    ("latents", [[0.0]]),
    ("callback_on_step_end", 3),
    ("callback_on_step_end_tensor_inputs", "latents"),
    ("return_dict", "no"),
    ("first_frame_replacement", "yes"),
    ("generator", "seed"),
    ("guide_scale", "1"),
    ("strength", 2.0),
    ("noise_warp", "on"),
    ("residual_scale", -1.0),
    ("negative_prompt_embeds", [1]),
    ("first_frame", "frame.png"),
    ("first_frame", torch.full((1, 3, 32, 32), float("nan"))),
    ("psi_images", [1, 2]),
    ("psi", "abc"),
    ("psi", torch.full((1, 32, 32), float("nan"))),
    ("psi", torch.zeros(3, 32, 32)),
]


@pytest.mark.parametrize("name, value", [pytest.param(n, v, id=f"{n}={v!r:.20}") for n, v in VIDEO_CASES])
def test_the_video_stage_called_directly_checks_each_argument_under_its_own_name(pipe, name, value):
    video = pipe.video_pipeline
    video.set_progress_bar_config(disable=True)
    args = {
        "first_frame": torch.rand(1, 3, 32, 32),
        "psi_images": torch.rand(1, 3, 32, 32),
        "psi": torch.zeros(1, 32, 32),
        "num_frames": 2,
        "num_inference_steps": 1,
        "output_type": "np",
        "noise_warp": True,  # reads psi even for a U-Net with a static guide
        name: value,
    }
    with pytest.raises(ValueError) as info:
        video("white smoke", **args)
    message = str(info.value)
    assert message.startswith(f"{name}: expected"), message


def test_the_video_stage_refuses_a_call_that_would_never_finish(pipe):
    video = pipe.video_pipeline
    start = time.monotonic()
    with pytest.raises(ValueError) as info:
        video("white smoke", first_frame=torch.rand(1, 3, 32, 32), psi_images=torch.rand(1, 3, 32, 32),
              height=4096, width=4096, num_frames=16, num_inference_steps=50, output_type="np")  # fmt: skip
    assert time.monotonic() - start < 10
    assert str(info.value).startswith("height/width: expected"), str(info.value)
