"""Condition-concatenated latent diffusion, the algorithm both sketch stages share.

Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6; Rombach et al. 2022: the sketch is encoded by its own autoencoder E_s
into a condition latent c, concatenated to the noisy target latent z_t along channels, and a `UNet2DModel`
denoises z_t with any diffusers scheduler (DDIM by default); the target autoencoder decodes the result. A call's
`guidance_scale` > 1 guides it (classifier-free guidance, Ho & Salimans 2022) against the blank sketch as the
unconditional input; a stage may guide with something else instead (`predict_noise`, `prepare_call`).
`SketchToStreamPipeline` (`pipeline_sketch_to_stream`) decodes with a `StreamFunctionAutoencoderKL` and returns
physical ψ and its rainbow image; `SketchToFirstFramePipeline` (`pipeline_sketch_to_first_frame`) returns the
first smoke frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import PIL.Image
import torch
from diffusers import AutoencoderKL, DiffusionPipeline, UNet2DModel
from diffusers.image_processor import VaeImageProcessor
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils import BaseOutput

from smoke_video.pipelines.call_checks import check_one_of
from smoke_video.pipelines.call_state import CallStateMixin
from smoke_video.pipelines.latents import (
    concat_condition,
    encode_sketch_condition,
    extra_step_kwargs,
    initial_noise,
    unscale_latents,
)
from smoke_video.pipelines.pipeline_folder import CustomPipelineFolderMixin
from smoke_video.pipelines.sketch_input import SketchInput, load_sketch


OUTPUT_TYPES = ("pil", "np", "pt", "latent")


@dataclass
class SketchConditionedLDMPipelineOutput(BaseOutput):
    """images: list of PIL images, (B, H, W, C) float array in [0, 1], (B, C, H, W) tensor in [0, 1], or latents."""

    images: list[PIL.Image.Image] | np.ndarray | torch.Tensor


class SketchConditionedLDMPipeline(CallStateMixin, CustomPipelineFolderMixin, DiffusionPipeline):
    r"""Sketch-conditioned latent diffusion: E_s(sketch) concatenated to z_t, `UNet2DModel` denoiser.

    Args:
        cond_vae ([`AutoencoderKL`]): encodes the (1-channel) sketch into the condition latent.
        vae ([`AutoencoderKL`]): encodes/decodes the target (ψ or the smoke frame).
        unet ([`UNet2DModel`]): in_channels = vae latent channels + cond_vae latent channels.
        scheduler ([`SchedulerMixin`]): any diffusers scheduler; DDIM by default in our presets.
    """

    model_cpu_offload_seq = "cond_vae->unet->vae"
    _callback_tensor_inputs = ["latents", "cond_latents"]
    sketch_argument = "sketch"  # the call's name for the sketch, in the errors of reading it

    def __init__(self, cond_vae: AutoencoderKL, vae: AutoencoderKL, unet: UNet2DModel, scheduler: SchedulerMixin):
        super().__init__()
        self.register_modules(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)
        self.vae_scale_factor = 2 ** (len(self.vae.config.block_out_channels) - 1) if vae is not None else 8
        self.image_processor = VaeImageProcessor(vae_scale_factor=self.vae_scale_factor, do_normalize=True)
        self._guidance_scale = 1.0  # during a call: its classifier-free guidance weight
        self._blank_latents: torch.Tensor | None = None  # during a guided call: E_s(blank sketch), (B, Cc, h, w)

    @property
    def default_size(self) -> tuple[int, int]:
        """(height, width) the U-Net was configured for, in pixels."""
        size = self.unet.config.sample_size
        h, w = (size, size) if isinstance(size, int) else tuple(size)
        return h * self.vae_scale_factor, w * self.vae_scale_factor

    def resolve_size(
        self, height: int | None, width: int | None, cond_latents: torch.Tensor | None
    ) -> tuple[int | None, int | None]:
        """The call's (height, width): as given, else the condition latents' size, else the U-Net's."""
        default_h, default_w = self.default_size
        if isinstance(cond_latents, torch.Tensor) and cond_latents.ndim == 4:
            default_h, default_w = (n * self.vae_scale_factor for n in cond_latents.shape[-2:])
        return (default_h if height is None else height), (default_w if width is None else width)

    @property
    def size_multiple(self) -> int:
        """Image sizes must be multiples of this: VAE downsampling x U-Net downsampling."""
        return self.vae_scale_factor * 2 ** (len(self.unet.config.down_block_types) - 1)

    def check_inputs(
        self,
        height: int,
        width: int,
        num_inference_steps: int,
        output_type: str,
        latents: torch.Tensor | None,
        callback_on_step_end_tensor_inputs: list[str],
        sketch: object = None,
        cond_latents: torch.Tensor | None = None,
    ) -> None:
        """Raise a ValueError saying what was expected and what came in."""
        check_one_of("sketch / cond_latents", sketch, cond_latents)
        if cond_latents is not None:
            expected_cond = (self.cond_vae.config.latent_channels, *self.latent_shape(height, width)[1:])
            if (
                not isinstance(cond_latents, torch.Tensor)
                or cond_latents.ndim != 4
                or tuple(cond_latents.shape[1:]) != expected_cond
            ):
                shape = (
                    tuple(cond_latents.shape)
                    if isinstance(cond_latents, torch.Tensor)
                    else type(cond_latents).__name__
                )
                raise ValueError(f"cond_latents: expected (B, {', '.join(map(str, expected_cond))}), got {shape}")
        m = self.size_multiple
        if not (isinstance(height, int) and isinstance(width, int) and height > 0 and width > 0):
            raise ValueError(f"expected positive integer height and width, got {height!r} x {width!r}")
        if height % m or width % m:
            raise ValueError(
                f"expected height and width divisible by {m} (VAE x U-Net downsampling), got {height} x {width}"
            )
        if not isinstance(num_inference_steps, int) or num_inference_steps < 1:
            raise ValueError(f"expected num_inference_steps >= 1, got {num_inference_steps!r}")
        steps = self.scheduler.config.get("num_train_timesteps", 1000)
        if num_inference_steps > steps:
            raise ValueError(
                f"num_inference_steps: expected at most the scheduler's {steps} training timesteps, got {num_inference_steps}"
            )
        if output_type not in OUTPUT_TYPES:
            raise ValueError(f"expected output_type in {OUTPUT_TYPES}, got {output_type!r}")
        expected = self.vae.config.latent_channels + self.cond_vae.config.latent_channels
        if self.unet.config.in_channels != expected:
            raise ValueError(
                f"expected unet.in_channels = vae + cond_vae latent channels = {expected}, got {self.unet.config.in_channels}"
            )
        cond_factor = 2 ** (len(self.cond_vae.config.block_out_channels) - 1)
        if cond_factor != self.vae_scale_factor:
            raise ValueError(
                f"expected cond_vae and vae with the same downsampling factor {self.vae_scale_factor}, got {cond_factor}"
            )
        unknown = [k for k in callback_on_step_end_tensor_inputs if k not in self._callback_tensor_inputs]
        if unknown:
            raise ValueError(
                f"expected callback_on_step_end_tensor_inputs in {self._callback_tensor_inputs}, got {unknown}"
            )
        expected = self.latent_shape(height, width)
        if latents is not None and latents.shape[1:] != expected:
            raise ValueError(f"expected latents (B, {', '.join(map(str, expected))}), got {tuple(latents.shape)}")

    def encode_condition(self, sketch: torch.Tensor) -> torch.Tensor:
        """Sketch (B, 1, H, W) in [0, 1] -> scaled condition latent (B, Cc, h, w), the posterior mode."""
        return encode_sketch_condition(self.cond_vae, sketch, self._execution_device)

    def latent_shape(self, height: int, width: int) -> tuple[int, int, int]:
        """(C, h, w) of one target latent at an image size of height x width."""
        return self.vae.config.latent_channels, height // self.vae_scale_factor, width // self.vae_scale_factor

    @property
    def unet_dtype(self) -> torch.dtype:
        """The U-Net's dtype, read once per call (`__call__` sets it) rather than at every step."""
        return getattr(self, "_unet_dtype", None) or self.unet.dtype

    def conditional_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output for one denoising step: z_t and the condition latent concatenated."""
        model_input = concat_condition(self.scheduler.scale_model_input(latents, t), cond_latents)
        return self.unet(model_input.to(self.unet_dtype), t).sample

    def blank_condition(self, like: torch.Tensor) -> torch.Tensor:
        """E_s of the blank sketch (no strokes), broadcast like `like` (B, Cc, h, w): the unconditional input."""
        scale = self.vae_scale_factor
        blank = torch.zeros(1, 1, like.shape[-2] * scale, like.shape[-1] * scale)
        return self.encode_condition(blank).to(like).expand_as(like)

    def predict_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output; guided against the blank sketch when guidance_scale > 1."""
        if not self.do_classifier_free_guidance:
            return self.conditional_noise(latents, t, cond_latents)
        if self._blank_latents is None:  # once per call: E_s(blank sketch) at this call's size and batch
            self._blank_latents = self.blank_condition(cond_latents)
        both = torch.cat([self._blank_latents, cond_latents])
        unconditional, conditional = self.conditional_noise(torch.cat([latents] * 2), t, both).chunk(2)
        return unconditional + self.guidance_scale * (conditional - unconditional)

    def prepare_call(self, batch_size: int) -> None:
        """Before the denoising loop, once the condition's batch size is known: a stage's own inputs checked and
        encoded (none here)."""

    def end_call(self) -> None:
        """After a call, failed or not: its state cleared."""
        self._blank_latents = None
        self._guidance_scale = 1.0

    def decode_latents(self, latents: torch.Tensor) -> torch.Tensor:
        """Scaled latents (B, C, h, w) -> decoded sample (B, C_out, H, W), nominally in [-1, 1]."""
        return self.vae.decode(unscale_latents(self.vae, latents.to(self.vae.dtype))).sample

    def postprocess(self, sample: torch.Tensor, output_type: str) -> BaseOutput:
        """Decoded sample -> the pipeline's output dataclass."""
        return SketchConditionedLDMPipelineOutput(
            images=self.image_processor.postprocess(sample, output_type=output_type)
        )

    def latent_output(self, latents: torch.Tensor) -> BaseOutput:
        return SketchConditionedLDMPipelineOutput(images=latents)

    # Adapted from diffusers.pipelines.stable_diffusion.StableDiffusionPipeline.__call__ (condition concatenated
    # to the latent instead of cross-attention text, guided against the blank sketch)
    @torch.no_grad()
    def __call__(
        self,
        sketch: SketchInput | list[SketchInput] | None = None,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int = 50,
        guidance_scale: float | None = None,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],  # noqa: B006 (diffusers' signature)
        cond_latents: torch.Tensor | None = None,
    ) -> BaseOutput | tuple:
        r"""Generate one target per sketch.

        Args:
            sketch: path, PIL image, array or tensor, or a list (see `smoke_video.pipelines.sketch_input`).
            cond_latents: instead of `sketch`, an already-encoded condition `(B, Cc, h, w)` (`encode_condition` of a
                normalised sketch), as diffusers pipelines take `prompt_embeds`: no sketch rules run again.
            height, width: output size in pixels; default the condition latents' size, else the U-Net's.
            num_inference_steps: denoising steps. eta: DDIM η (ignored by other schedulers).
            guidance_scale: classifier-free guidance weight (1 = none; `predict_noise`); None: the pipeline's
                `sampling_guidance_scale` (its training's record), 1 where it records none.
            generator: a `torch.Generator` (or one per sketch) for reproducible sampling.
            latents: initial noise (B, C, h, w) instead of sampling it.
            output_type: "pil", "np", "pt" or "latent". return_dict: return the output dataclass, else a tuple.
            callback_on_step_end: `fn(pipe, step, timestep, tensors) -> dict`, may replace "latents".
        """
        # 1. Check inputs
        if guidance_scale is None:
            guidance_scale = self.config.get("sampling_guidance_scale", 1.0)
        check_guidance_scale(guidance_scale, "guidance_scale")
        height, width = self.resolve_size(height, width, cond_latents)
        self.check_inputs(
            height,
            width,
            num_inference_steps,
            output_type,
            latents,
            callback_on_step_end_tensor_inputs,
            sketch=sketch,
            cond_latents=cond_latents,
        )
        device = self._execution_device

        # 2. Normalise the sketch and encode it (unless given encoded)
        if cond_latents is None:
            sketch = load_sketch(sketch, height, width, name=self.sketch_argument)
            cond_latents = self.encode_condition(sketch)  # (B, Cc, h, w)
        cond_latents = cond_latents.to(device)
        batch_size = cond_latents.shape[0]

        # 3. The stage's own inputs (`prepare_call`), timesteps
        self._guidance_scale = float(guidance_scale)  # the blank condition is encoded at the first guided step
        try:
            self.prepare_call(batch_size)
            self._unet_dtype = self.unet.dtype  # once per call: diffusers' `dtype` walks every submodule (~1 ms)
            self.scheduler.set_timesteps(num_inference_steps, device=device)
            timesteps = self.scheduler.timesteps
            self._num_timesteps = len(timesteps)

            # 4. Initial latents
            shape = (batch_size, *self.latent_shape(height, width))  # noise from `randn_tensor` x init sigma
            latents = initial_noise(shape, self.scheduler, generator, latents, cond_latents.dtype, device)
            step_kwargs = extra_step_kwargs(self.scheduler, generator, eta)

            # 5. Denoising loop
            with self.progress_bar(total=num_inference_steps) as progress_bar:
                for i, t in enumerate(timesteps):
                    model_output = self.predict_noise(latents, t, cond_latents)
                    latents = self.scheduler.step(model_output, t, latents, **step_kwargs).prev_sample
                    if callback_on_step_end is not None:
                        step_tensors = {"latents": latents, "cond_latents": cond_latents}
                        callback_kwargs = {k: step_tensors[k] for k in callback_on_step_end_tensor_inputs}
                        callback_outputs = callback_on_step_end(self, i, t, callback_kwargs)
                        latents = callback_outputs.pop("latents", latents)
                    progress_bar.update()

            # 6. Decode and post-process (a NaN/Inf anywhere is an error, never an output)
            if not bool(torch.isfinite(latents).all()):
                raise ValueError("latents: expected finite values after denoising, got NaN or Inf (broken weights?)")
            if output_type == "latent":
                output = self.latent_output(latents)
            else:
                sample = self.decode_latents(latents)
                if not bool(torch.isfinite(sample).all()):
                    raise ValueError("output: expected finite values from the VAE decoder, got NaN or Inf")
                output = self.postprocess(sample, output_type)

            # 7. Offload
            self.maybe_free_model_hooks()
            return output if return_dict else output.to_tuple()
        finally:
            self._unet_dtype = None
            self.end_call()


def check_guidance_scale(value: Any, name: str) -> None:
    """A classifier-free guidance weight is a finite number >= 0 (1 = none)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")


def check_num_inference_steps(value: Any, name: str) -> None:
    """A recorded number of denoising steps is None (the call's default) or an int >= 1."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"{name}: expected None or an integer >= 1, got {value!r}")
