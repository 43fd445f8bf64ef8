"""One `SmokeVideoPipeline` call checked and resolved before its stages run (`SmokeVideoPipeline.prepare_call`)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from smoke_video.models.unet_motion_control import DEFAULT_NUM_INFERENCE_STEPS
from smoke_video.pipelines import call_checks
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import OUTPUT_TYPES
from smoke_video.pipelines.sketch_input import (
    MIN_STROKE_CONTRAST,
    decode_images,
    load_sketch,
    mask_tensor,
    sketch_tensor,
)


# `SmokeVideoPipeline.__call__`'s arguments that go to the video stage as they are (with the resolved guidance)
VIDEO_OPTIONS = (
    "num_frames",
    "num_inference_steps",
    "negative_prompt",
    "motion_scale",
    "motion_control_timestep_threshold",
    "guide_scale",
    "strength",
    "noise_warp",
    "residual_scale",
    "noise_correlation",
    "first_frame_replacement",
    "latents",
    "output_type",
    "callback_on_step_end",
    "callback_on_step_end_tensor_inputs",
)


@dataclass
class PreparedCall:
    """A checked call: the normalised conditions (B, 1, H, W), the prompts and every stage's resolved settings."""

    sketches: torch.Tensor  # (B, 1, H, W), strokes 1: the stream stage's condition
    masked_sketch: torch.Tensor  # (B, 1, H, W): the first-frame stage's condition
    prompts: list[str]  # one per sketch
    prompt: str | list[str]  # as given (the style step's)
    height: int
    width: int
    ldm_steps: int  # the stream stage's denoising steps
    psi_guidance_scale: float | None  # None: the stream stage view's own
    first_frame_guidance_scale: float
    first_frame_num_inference_steps: int
    style: Callable | None
    generator: torch.Generator | list[torch.Generator] | None
    video_options: dict[str, Any] = field(default_factory=dict)  # VIDEO_OPTIONS and guidance_scale


def masked_sketch_condition(
    sketch: torch.Tensor,
    sketch_sizes: list[tuple[int, int]],
    first_frame_sketch: Any,
    erase_mask: Any,
    height: int,
    width: int,
) -> torch.Tensor:
    """The first-frame condition (B, 1, H, W): `first_frame_sketch`, or the sketch minus `erase_mask`, or the sketch.

    `sketch` is the normalised sketch and `sketch_sizes` the sizes of the user's images before letterboxing.
    """
    batch = sketch.shape[0]
    if first_frame_sketch is not None:
        masked = load_sketch(first_frame_sketch, height, width, name="first_frame_sketch")
        name = "first_frame_sketch"
    elif erase_mask is not None:
        mask_images = decode_images(erase_mask, "erase_mask")  # read once: sizes and mask
        mask = mask_tensor(mask_images, height, width)  # (B or 1, 1, H, W), 1 = erase
        if mask.shape[0] not in (1, batch):
            raise ValueError(f"erase_mask: expected 1 or {batch} masks (one per sketch), got {mask.shape[0]}")
        for i, sketch_size in enumerate(sketch_sizes):  # same size -> both letterbox to the same pixels
            mask_size = mask_images[0 if len(mask_images) == 1 else i].shape[:2]
            if mask_size != sketch_size:
                raise ValueError(f"erase_mask: expected the sketch's size {sketch_size}, got {mask_size}")
        masked = sketch * (1.0 - mask)
        if bool((masked.flatten(1).amax(1) < MIN_STROKE_CONTRAST).any()):
            raise ValueError("erase_mask: expected some strokes to remain for the first frame, got all erased")
        name = "erase_mask"
    else:
        return sketch
    if masked.shape[0] not in (1, batch):
        raise ValueError(f"{name}: expected 1 or {batch} images (one per sketch), got {masked.shape[0]}")
    return masked.expand(batch, -1, -1, -1)


def check_call_inputs(
    pipe: Any,
    prompt: str | list[str],
    batch_size: int,
    num_frames: int,
    height: int,
    width: int,
    output_type: str,
    first_frame_sketch: Any,
    erase_mask: Any,
    style: Callable | None,
) -> None:
    """`SmokeVideoPipeline.check_inputs`: a ValueError saying what was expected and what came in (the stages check
    the rest)."""
    if isinstance(prompt, (list, tuple)):
        if len(prompt) != batch_size:
            raise ValueError(f"prompt: expected {batch_size} prompts (one per sketch), got {len(prompt)}")
    elif not isinstance(prompt, str):
        raise ValueError(f"prompt: expected a string or a list of strings, got {type(prompt).__name__}")
    max_frames = pipe.unet.config.motion_max_seq_length  # checked here too, before the two LDMs run
    if not isinstance(num_frames, int) or not 1 <= num_frames <= max_frames:
        raise ValueError(f"num_frames: expected an integer in [1, {max_frames}], got {num_frames!r}")
    if output_type not in OUTPUT_TYPES:
        raise ValueError(f"output_type: expected one of {OUTPUT_TYPES}, got {output_type!r}")
    multiple = math.lcm(
        pipe.stream_pipeline.size_multiple,
        pipe.first_frame_pipeline.size_multiple,
        pipe.video_pipeline.vae_scale_factor,  # the video U-Net takes any latent size (see its check_inputs)
    )
    if height % multiple or width % multiple:
        raise ValueError(
            f"height/width: expected multiples of {multiple} (VAE x U-Net downsampling), got {height}x{width}"
        )
    call_checks.check_one_of("first_frame_sketch / erase_mask", first_frame_sketch, erase_mask, required=False)
    if style is not None and not callable(style) and not isinstance(style, (str, os.PathLike)):
        raise ValueError(
            f"style: expected a LoRAStyleStep (or a callable), a style name or LoRA folder, or None, got "
            f"{type(style).__name__}"
        )


def sketch_steps(num_inference_steps: int | None, sketch_num_inference_steps: int | None) -> int:
    """The two LDMs' steps: `sketch_num_inference_steps`, else the call's `num_inference_steps`, else 25."""
    if sketch_num_inference_steps is not None:
        return sketch_num_inference_steps
    return DEFAULT_NUM_INFERENCE_STEPS if num_inference_steps is None else num_inference_steps


def check_cost(
    pipe: Any,
    batch_size: int,
    num_frames: int,
    height: int,
    width: int,
    num_inference_steps: int,
    sketch_num_inference_steps: int | None,
    first_frame_num_inference_steps: int | None,
    guidance_scale: float,
    first_frame_guidance_scale: float | None,
    psi_guidance_scale: float | None,
) -> None:
    """Refuse a call whose sketch stages, letterboxing and video U-Net would not fit in memory or would run
    longer than `max_call_seconds`, naming the size that would (`call_checks.check_call_cost`)."""
    ldm_steps = sketch_steps(num_inference_steps, sketch_num_inference_steps)
    frame_guidance, frame_steps = pipe.first_frame_sampling(
        first_frame_guidance_scale, first_frame_num_inference_steps, ldm_steps
    )
    psi_guidance = pipe.config.psi_guidance_scale if psi_guidance_scale is None else psi_guidance_scale
    video_steps = pipe.video_pipeline.num_inference_steps_option(num_inference_steps)
    steps = {"stream": ldm_steps, "first_frame": frame_steps, "video": video_steps, "frames": num_frames}
    copies = {"stream": 2 if psi_guidance > 1 else 1, "first_frame": 2 if frame_guidance > 1 else 1}
    copies["video"] = 2 if guidance_scale > 1 else 1
    multiple = math.lcm(pipe.stream_pipeline.size_multiple, pipe.first_frame_pipeline.size_multiple,
                        pipe.video_pipeline.vae_scale_factor)  # fmt: skip
    call_checks.check_call_cost(
        pipe, batch_size, height, width, steps, copies, multiple, max_seconds=pipe.max_call_seconds
    )


def prepare_call(pipe: Any, o: dict[str, Any]) -> PreparedCall:
    """`SmokeVideoPipeline.prepare_call` on `o`, every argument of `__call__` (its defaults filled in)."""
    call_checks.check_call_arguments(pipe, {k: v for k, v in o.items() if k != "sketch"})
    sketch, prompt = o["sketch"], o["prompt"]
    height, width = pipe.default_size
    height = height if o["height"] is None else o["height"]
    width = width if o["width"] is None else o["width"]
    if not (isinstance(height, int) and isinstance(width, int) and height > 0 and width > 0):
        raise ValueError(f"height/width: expected positive integers, got {height!r} x {width!r}")
    guidance = pipe.config.video_guidance_scale if o["guidance_scale"] is None else o["guidance_scale"]
    sketch_images = decode_images(sketch, "sketch")
    batch_size, num_frames = len(sketch_images), o["num_frames"]
    steps = pipe.video_pipeline.num_inference_steps_option(o["num_inference_steps"])  # the video's
    first_frame_sketch, erase_mask, negative_prompt = (
        o["first_frame_sketch"],
        o["erase_mask"],
        o["negative_prompt"],
    )
    check_call_inputs(
        pipe,
        prompt,
        batch_size,
        num_frames,
        height,
        width,
        o["output_type"],
        first_frame_sketch,
        erase_mask,
        o["style"],
    )
    # the video stage's checks too, before the two LDMs run (a NaN guidance scale must not cost two stages)
    video = pipe.video_pipeline
    video.check_inputs(
        prompt, negative_prompt, num_frames, height, width, steps, "pt", o["latents"],
        o["callback_on_step_end_tensor_inputs"],
    )  # fmt: skip
    video.check_scales(guidance, o["motion_scale"], o["motion_control_timestep_threshold"], steps)
    call_checks.check_generator(o["generator"], batch_size)
    copies = 2 if guidance > 1 else 1  # the whole call's time, the video stage's included, is check_cost's
    video.check_memory(batch_size, num_frames, height, width, copies=copies, max_seconds=math.inf)
    # the sketch stages' and the letterboxing's memory, and the whole call's time, before the letterboxing
    check_cost(pipe, batch_size, num_frames, height, width, o["num_inference_steps"], o["sketch_num_inference_steps"],
                    o["first_frame_num_inference_steps"], guidance, o["first_frame_guidance_scale"],
                    o["psi_guidance_scale"])  # fmt: skip
    sketches = sketch_tensor(sketch_images, height, width)  # (B, 1, H, W), strokes 1
    ldm_steps = sketch_steps(o["num_inference_steps"], o["sketch_num_inference_steps"])
    first_frame_guidance, first_frame_steps = pipe.first_frame_sampling(
        o["first_frame_guidance_scale"], o["first_frame_num_inference_steps"], ldm_steps
    )
    sizes = [tuple(image.shape[:2]) for image in sketch_images]
    masked_sketch = masked_sketch_condition(sketches, sizes, first_frame_sketch, erase_mask, height, width)
    video_options = {**{key: o[key] for key in VIDEO_OPTIONS}, "num_inference_steps": steps}
    return PreparedCall(
        sketches=sketches,
        masked_sketch=masked_sketch,
        prompts=[prompt] * batch_size if isinstance(prompt, str) else list(prompt),
        prompt=prompt,
        height=height,
        width=width,
        ldm_steps=ldm_steps,
        psi_guidance_scale=o["psi_guidance_scale"],
        first_frame_guidance_scale=first_frame_guidance,
        first_frame_num_inference_steps=first_frame_steps,
        style=pipe.load_style(o["style"]) if isinstance(o["style"], (str, os.PathLike)) else o["style"],
        generator=o["generator"],
        video_options={**video_options, "guidance_scale": guidance},
    )
