"""The optional style step: restyle the first frame with a style LoRA on an image-to-image pipeline.

Dissertation Sec. 6.2 (Fig. 6.5-6.7) and Fig. 7.1 (the optional "style transferred block"): a LoRA (Hu et al.
2022) trained on a few stylised smoke images steers an image-to-image diffusion model (SDEdit, Meng et al. 2022)
that keeps the smoke's shape; its prompt starts with the LoRA's trigger token. Here the LoRA loads with diffusers'
`load_lora_weights` (peft) from a local folder or file into any pipeline that has it and takes
`image=` + `strength=` - `StableDiffusionImg2ImgPipeline`, or `StableDiffusionXLImg2ImgPipeline` where a user
has SDXL. Two knobs: `strength` (how much of the frame is re-noised, 0..1) and `lora_scale` (the LoRA's weight).

`smoke_matte` (optional, (low, high)): the styled frame is held to the unstyled frame's smoke, its own background
elsewhere (`style_matte.py`); the shipped styles record theirs in `style.json`.

`timestep_spacing` (optional): the step samples with the pipeline's scheduler re-made with this spacing (swapped in
for the call only). With "trailing", img2img at `strength` s and `num_inference_steps` N starts at t = s T for any
N, so a style LoRA trained for one step (`train_style_lora.py --paired_one_step`: int(N s) = 1) runs exactly the
step it learned; with the other spacings the last steps of a schedule sit near t = 0.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from diffusers import DiffusionPipeline
from diffusers.schedulers.scheduling_utils import SchedulerMixin

from smoke_video.pipelines.style_matte import check_smoke_matte, hold_to_smoke


TIMESTEP_SPACINGS = (None, "linspace", "leading", "trailing")
ONE_STEP_SPACING = "trailing"  # a one-step style's spacing: img2img at strength s then starts at t = s T


def img2img_timesteps(scheduler: SchedulerMixin, num_inference_steps: int, strength: float) -> list[int]:
    """The timesteps diffusers' img2img runs at `strength` of a `num_inference_steps` schedule (its
    `get_timesteps`), on a copy of `scheduler` (its own state is left alone)."""
    schedule = type(scheduler).from_config(scheduler.config)
    schedule.set_timesteps(num_inference_steps)
    start = max(num_inference_steps - min(int(num_inference_steps * strength), num_inference_steps), 0)
    return [int(t) for t in schedule.timesteps[start * schedule.order :]]


def one_step_timestep(scheduler: SchedulerMixin, num_inference_steps: int, strength: float) -> int:
    """The one timestep img2img runs at `strength` of `num_inference_steps`; an error unless it is exactly one."""
    steps = img2img_timesteps(scheduler, num_inference_steps, strength)
    if len(steps) != 1:
        raise ValueError(
            f"one-step style: expected one img2img step at strength {strength} of {num_inference_steps}, got {steps}"
        )
    return steps[0]


class LoRAStyleStep:
    """Img2img (SDEdit, Meng et al. 2022) with a style LoRA (Hu et al. 2022) applied to first frames in [0, 1]."""

    def __init__(
        self,
        pipeline: DiffusionPipeline,
        prompt: str | None = None,
        strength: float = 0.5,
        lora_scale: float = 1.0,
        adapter_name: str | None = None,
        num_inference_steps: int = 20,
        guidance_scale: float = 7.5,
        negative_prompt: str | None = None,
        timestep_spacing: str | None = None,
        smoke_matte: Sequence[float] | None = None,
    ):
        for attr in ("load_lora_weights", "set_adapters"):
            if not hasattr(pipeline, attr):
                raise ValueError(
                    f"LoRAStyleStep: expected an image-to-image pipeline with LoRA support (e.g. "
                    f"StableDiffusionImg2ImgPipeline), got {type(pipeline).__name__} without `{attr}`"
                )
        if not 0.0 < strength <= 1.0:
            raise ValueError(f"LoRAStyleStep: expected 0 < strength <= 1, got {strength}")
        if not isinstance(num_inference_steps, int) or num_inference_steps < 1:
            raise ValueError(f"LoRAStyleStep: expected num_inference_steps >= 1, got {num_inference_steps!r}")
        if timestep_spacing not in TIMESTEP_SPACINGS:
            raise ValueError(
                f"LoRAStyleStep: expected timestep_spacing in {TIMESTEP_SPACINGS}, got {timestep_spacing!r}"
            )
        if int(num_inference_steps * strength) < 1:
            raise ValueError(
                f"LoRAStyleStep: expected num_inference_steps x strength >= 1 (at least one img2img step), got "
                f"{num_inference_steps} x {strength}"
            )
        self.smoke_matte = check_smoke_matte(smoke_matte, "LoRAStyleStep: smoke_matte")
        self.pipeline = pipeline
        self.prompt = prompt  # None: use the video prompt; a LoRA's trigger token belongs at its start
        self.strength = strength
        self.lora_scale = lora_scale
        self.adapter_name = adapter_name  # None: run the pipeline as is (no LoRA loaded)
        self.num_inference_steps = num_inference_steps
        self.guidance_scale = guidance_scale
        self.negative_prompt = negative_prompt
        self.scheduler = (
            None
            if timestep_spacing is None
            else type(pipeline.scheduler).from_config(pipeline.scheduler.config, timestep_spacing=timestep_spacing)
        )

    @classmethod
    def from_lora(
        cls,
        pipeline: DiffusionPipeline,
        lora: str | os.PathLike,
        weight_name: str | None = None,
        adapter_name: str = "style",
        **kwargs,
    ) -> "LoRAStyleStep":
        """Load a diffusers-format LoRA (a local folder, with `weight_name` if it holds several files, or one file)."""
        lora = os.fspath(lora)
        if os.path.isfile(lora):
            lora, weight_name = os.path.dirname(lora) or ".", os.path.basename(lora)
        elif not os.path.isdir(lora):
            raise ValueError(f"LoRAStyleStep.from_lora: expected a local LoRA folder or file, got {lora!r}")
        pipeline.load_lora_weights(lora, weight_name=weight_name, adapter_name=adapter_name, local_files_only=True)
        return cls(pipeline, adapter_name=adapter_name, **kwargs)

    def __call__(
        self,
        image: torch.Tensor,
        prompt: str | list[str],
        generator: torch.Generator | list[torch.Generator] | None = None,
    ) -> torch.Tensor:
        """Restyle first frames (B, 3, H, W) in [0, 1] -> (B, 3, H, W) in [0, 1]; `self.prompt` overrides `prompt`."""
        if image.ndim != 4 or image.shape[1] != 3:
            raise ValueError(f"LoRAStyleStep: expected first frames (B, 3, H, W), got {tuple(image.shape)}")
        batch = image.shape[0]
        prompt = self.prompt if self.prompt is not None else prompt
        prompts = [prompt] * batch if isinstance(prompt, str) else list(prompt)
        if len(prompts) != batch:
            raise ValueError(f"LoRAStyleStep: expected {batch} prompts (one per frame), got {len(prompts)}")
        if self.adapter_name is not None:
            self.pipeline.set_adapters([self.adapter_name], adapter_weights=[self.lora_scale])
        scheduler = self.pipeline.scheduler
        if self.scheduler is not None:
            self.pipeline.scheduler = self.scheduler
        try:
            styled = self.pipeline(
                prompt=prompts,
                image=image,
                strength=self.strength,
                num_inference_steps=self.num_inference_steps,
                guidance_scale=self.guidance_scale,
                negative_prompt=self.negative_prompt,
                generator=generator,
                output_type="pt",
            ).images  # (B, 3, H, W) in [0, 1]
        finally:
            self.pipeline.scheduler = scheduler
        styled = styled.to(image.device, image.dtype)
        return styled if self.smoke_matte is None else hold_to_smoke(styled, image, self.smoke_matte)
