"""Run `SmokeVideoPipeline`'s three stages one after the other, yielding after each, so a page can show them.

`run_stages` drives the pipeline's own staged call (`SmokeVideoPipeline.prepare_call` and `generate_stages`, the
steps of its `__call__`), so the same seed gives the same video as the combined call.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from smoke_video.studio.errors import StudioInputError


STAGES = ("psi", "first_frame", "video")  # in the order they run
NO_STYLE = "none"  # the style dropdown's entry for no style step
MAX_STYLE_SCALE = 10.0  # as `pipelines.style_library.MAX_LORA_SCALE`
STAGE_TITLES = {"psi": "sketch → ψ", "first_frame": "masked sketch → first frame", "video": "first frame + ψ → video"}


@dataclass(frozen=True)
class GenerationSettings:
    """What the page's controls set (the rest of `SmokeVideoPipeline.__call__`'s arguments keep their defaults)."""

    prompt: str
    negative_prompt: str | None = None
    seed: int = 0
    num_frames: int = 16
    steps: int = 25  # denoising steps of the sketch->ψ stage (the video and the first frame: the model's own)
    guidance_scale: float | None = None  # the video stage's guidance; None: the model's own (video_guidance_scale)
    motion_scale: float = 1.0  # OMCM feature scale (0 = no motion control)
    style: str | None = None  # a style the model ships (its `available_styles()`), or None: no style step
    style_strength: float = 0.02  # the style's img2img strength, in (0, 1] (the shipped styles' own: one step)
    style_scale: float = 1.0  # the style LoRA's weight (0 = img2img without it)

    @classmethod
    def from_controls(
        cls,
        prompt: str | None,
        negative_prompt: str | None,
        seed: float | None,
        num_frames: float | None,
        steps: float | None,
        guidance_scale: float | None,
        motion_scale: float | None,
        style: str | None = None,
        style_strength: float | None = 0.02,
        style_scale: float | None = 1.0,
    ) -> "GenerationSettings":
        """Settings from the page's raw control values, as its number fields send them (None for an emptied
        field); unreadable ones (anything else a request brings) are named."""

        def number(name: str, value: Any, integer: bool) -> int | float:
            try:
                as_float = float(value)
            except (TypeError, ValueError):
                raise StudioInputError(f"{name}: expected a number, got {value!r}") from None
            if not integer:
                return as_float
            if not as_float.is_integer():
                raise StudioInputError(f"{name}: expected an integer, got {value!r}")
            return int(as_float)

        return cls(
            prompt=prompt or "",
            negative_prompt=(negative_prompt or "").strip() or None,
            seed=number("seed", seed, True),
            num_frames=number("number of frames", num_frames, True),
            steps=number("steps", steps, True),
            guidance_scale=number("guidance", guidance_scale, False),
            motion_scale=number("motion scale", motion_scale, False),
            style=None if style in (None, "", NO_STYLE) else style,
            style_strength=number("style strength", style_strength, False),
            style_scale=number("style scale", style_scale, False),
        )

    def check(self, max_frames: int) -> None:
        """Raise StudioInputError "name: expected X, got Y" for the first bad setting."""
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise StudioInputError("prompt: expected a text prompt, got an empty one")
        for name, value, low, high in (
            ("seed", self.seed, 0, 2**63 - 1),
            ("number of frames", self.num_frames, 1, max_frames),
            ("steps", self.steps, 1, 1000),
        ):
            if not isinstance(value, int) or not low <= value <= high:
                raise StudioInputError(f"{name}: expected an integer in [{low}, {high}], got {value!r}")
        for name, value in (("guidance", self.guidance_scale), ("motion scale", self.motion_scale)):
            if name == "guidance" and value is None:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise StudioInputError(f"{name}: expected a finite number, got {value!r}")
        if self.style is not None and not isinstance(self.style, str):
            raise StudioInputError(f"style: expected a style name or none, got {self.style!r}")
        if not (isinstance(self.style_strength, (int, float)) and 0.0 < self.style_strength <= 1.0):
            raise StudioInputError(f"style strength: expected a number in (0, 1], got {self.style_strength!r}")
        if not (isinstance(self.style_scale, (int, float)) and 0.0 <= self.style_scale <= MAX_STYLE_SCALE):
            raise StudioInputError(
                f"style scale: expected a number in [0, {MAX_STYLE_SCALE:g}], got {self.style_scale!r}"
            )


@dataclass(frozen=True)
class StageResult:
    """Everything known after `stage` ran (later stages' fields are None), NumPy, image layout."""

    stage: str  # one of STAGES: the stage that just finished
    psi: np.ndarray  # (H, W) float32 physical ψ
    psi_image: np.ndarray  # (H, W, 3) float32 in [0, 1], its rainbow image (the OMCM input)
    masked_sketch: np.ndarray  # (H, W) float32 in [0, 1], strokes 1: the first-frame condition
    first_frame: np.ndarray | None = None  # (H, W, 3) float32 in [0, 1]
    styled_first_frame: np.ndarray | None = None  # (H, W, 3): the style step's, the video's start (None: no style)
    frames: np.ndarray | None = None  # (F, H, W, 3) float32 in [0, 1]


StepCallback = Callable[[str, int, int], None]  # (stage, steps done, steps in all)


def _step_callback(on_step: StepCallback | None, stage: str, total: int) -> Callable | None:
    """A diffusers `callback_on_step_end` that reports each finished step of `stage` (and changes nothing)."""
    if on_step is None:
        return None

    def callback(pipe: Any, step: int, timestep: Any, tensors: dict) -> dict:
        on_step(stage, step + 1, total)
        return {}

    return callback


def run_stages(
    pipe: Any,
    sketch: Any,
    settings: GenerationSettings,
    erase_mask: Any = None,
    on_step: StepCallback | None = None,
) -> Iterator[StageResult]:
    """Yield a StageResult after each stage of `pipe` (a `SmokeVideoPipeline`) on one sketch.

    The pipeline's own staged call (`prepare_call`, `generate_stages`), so the page shows what `pipe(...)` makes.
    `sketch` and `erase_mask` follow the pipeline's input rules; the video is `pipe.default_size`. Bad input
    raises `StudioInputError` before any stage runs (the pipeline's own checks, passed on as they are).
    `on_step(stage, done, total)` is called after every denoising step.
    """
    settings.check(pipe.unet.config.motion_max_seq_length)
    video_steps = pipe.video_pipeline.num_inference_steps_option(None)  # the model's own, as `generate`'s
    try:
        style = None
        if settings.style is not None:
            style = pipe.load_style(settings.style, strength=settings.style_strength, lora_scale=settings.style_scale)
        call = pipe.prepare_call(
            sketch,
            settings.prompt,
            erase_mask=erase_mask,
            num_frames=settings.num_frames,
            sketch_num_inference_steps=settings.steps,
            guidance_scale=settings.guidance_scale,
            negative_prompt=settings.negative_prompt or None,
            motion_scale=settings.motion_scale,
            style=style,
            generator=torch.Generator().manual_seed(settings.seed),
            output_type="np",
            callback_on_step_end=_step_callback(on_step, "video", video_steps),
        )
        if call.sketches.shape[0] != 1:
            raise ValueError(f"sketch: expected one image, got {call.sketches.shape[0]}")
    except ValueError as err:
        raise StudioInputError(str(err)) from None

    callbacks = {
        "stream": _step_callback(on_step, "psi", call.ldm_steps),
        "first_frame": _step_callback(on_step, "first_frame", call.first_frame_num_inference_steps),
    }
    result = None
    for stage, out in pipe.generate_stages(call, callbacks):
        if stage == "stream":
            result = StageResult(
                stage="psi",
                psi=out["psi"][0, 0].float().numpy(),  # (H, W)
                psi_image=out["psi_image"][0].permute(1, 2, 0).float().numpy(),  # (H, W, 3)
                masked_sketch=call.masked_sketch[0, 0].float().numpy(),  # (H, W)
            )
        elif stage == "first_frame":
            first_frame = out["first_frame"][0].permute(1, 2, 0).float().numpy()  # (H, W, 3)
            styled = out["styled_first_frame"]
            styled = None if styled is None else styled[0].permute(1, 2, 0).float().numpy()
            result = dataclasses.replace(
                result, stage="first_frame", first_frame=first_frame, styled_first_frame=styled
            )
        else:
            frames = np.asarray(out["frames"][0], dtype=np.float32)  # (F, H, W, 3) in [0, 1]
            result = dataclasses.replace(result, stage="video", frames=frames)
        yield result
