"""Condition-concatenated latent diffusion: sketch -> ψ and masked sketch -> first frame.

One algorithm (Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6; Rombach et al. 2022): the sketch is
encoded by its own autoencoder E_s into a condition latent c, concatenated to the noisy
target latent z_t along channels, and a `UNet2DModel` denoises z_t with any diffusers
scheduler (DDIM by default); the target autoencoder decodes the result.
`SketchToStreamPipeline` decodes with a `StreamFunctionAutoencoderKL` and returns physical ψ
and its rainbow image; `SketchToFirstFramePipeline` returns the first smoke frame.

The first frame also follows the prompt (its smoke colour and background): the stage has a small CLIP text
encoder of its own (`CLIPTextModelWithProjection`), whose projected pooled embedding - width = the U-Net's
time-embedding width - enters the `UNet2DModel` through `class_embed_type="identity"`, i.e. it is added to the
time embedding that every ResNet block receives (the class conditioning of Dhariwal & Nichol 2021; unCLIP's
decoder adds its CLIP image embedding to the time embedding the same way). Chosen over cross-attention
(`UNet2DConditionModel`) because what the prompt sets here - smoke colour, background, thickness - is global, not
spatial; the masked sketch (concatenated, unchanged) says where. It keeps the stage's `UNet2DModel`, its
concatenated condition and its cost (one vector per image, no attention over tokens). Classifier-free guidance
(Ho & Salimans 2022) uses the empty prompt as the unconditional one; `train_sketch_ldm --task first_frame`
drops prompts with probability `--prompt_dropout` (default 0.1) so that it is learned. The stream stage
(sketch -> ψ) takes no text.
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
from transformers import CLIPTextModelWithProjection, CLIPTokenizer

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines.latents import (
    concat_condition,
    extra_step_kwargs,
    initial_noise,
    scale_latents,
    unscale_latents,
)
from smoke_video.pipelines.pipeline_folder import CustomPipelineFolderMixin
from smoke_video.pipelines.sketch_input import SketchInput, load_sketch
from smoke_video.psi_image_torch import psi_to_rgb


OUTPUT_TYPES = ("pil", "np", "pt", "latent")


@dataclass
class SketchConditionedLDMPipelineOutput(BaseOutput):
    """images: list of PIL images, (B, H, W, C) float array in [0, 1], (B, C, H, W) tensor in [0, 1], or latents."""

    images: list[PIL.Image.Image] | np.ndarray | torch.Tensor


@dataclass
class SketchToStreamPipelineOutput(BaseOutput):
    """psi: physical ψ, (B, H, W) array ("pil"/"np") or (B, 1, H, W) tensor ("pt"); None for "latent".

    psi_image: its rainbow colormap (red = +, blue = -, per-sample max |ψ|) as PIL images, a (B, H, W, 3)
    float array in [0, 1], or a (B, 3, H, W) tensor in [0, 1]; None for "latent".
    latents: the denoised ψ latents (B, C, h, w) for "latent", else None.
    """

    psi: np.ndarray | torch.Tensor | None
    psi_image: list[PIL.Image.Image] | np.ndarray | torch.Tensor | None
    latents: torch.Tensor | None = None


class SketchConditionedLDMPipeline(CustomPipelineFolderMixin, DiffusionPipeline):
    r"""Sketch-conditioned latent diffusion: E_s(sketch) concatenated to z_t, `UNet2DModel` denoiser.

    Args:
        cond_vae ([`AutoencoderKL`]): encodes the (1-channel) sketch into the condition latent.
        vae ([`AutoencoderKL`]): encodes/decodes the target (ψ or the smoke frame).
        unet ([`UNet2DModel`]): in_channels = vae latent channels + cond_vae latent channels.
        scheduler ([`SchedulerMixin`]): any diffusers scheduler; DDIM by default in our presets.
    """

    model_cpu_offload_seq = "cond_vae->unet->vae"
    _callback_tensor_inputs = ["latents", "cond_latents"]

    def __init__(self, cond_vae: AutoencoderKL, vae: AutoencoderKL, unet: UNet2DModel, scheduler: SchedulerMixin):
        super().__init__()
        self.register_modules(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)
        self.vae_scale_factor = 2 ** (len(self.vae.config.block_out_channels) - 1) if vae is not None else 8
        self.image_processor = VaeImageProcessor(vae_scale_factor=self.vae_scale_factor, do_normalize=True)
        self._guidance_scale = 1.0  # during a guided call of a subclass: its classifier-free guidance weight

    @property
    def guidance_scale(self) -> float:
        return self._guidance_scale

    @property
    def do_classifier_free_guidance(self) -> bool:
        return self._guidance_scale > 1.0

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
        if (sketch is None) == (cond_latents is None):
            raise ValueError(
                "sketch / cond_latents: expected exactly one of them, got "
                + ("both" if sketch is not None else "neither")
            )
        if cond_latents is not None:
            expected_cond = (
                self.cond_vae.config.latent_channels,
                height // self.vae_scale_factor,
                width // self.vae_scale_factor,
            )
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
        if latents is not None and latents.shape[1:] != (
            self.vae.config.latent_channels,
            height // self.vae_scale_factor,
            width // self.vae_scale_factor,
        ):
            raise ValueError(
                f"expected latents (B, {self.vae.config.latent_channels}, {height // self.vae_scale_factor}, "
                f"{width // self.vae_scale_factor}), got {tuple(latents.shape)}"
            )

    def encode_condition(self, sketch: torch.Tensor) -> torch.Tensor:
        """Sketch (B, 1, H, W) in [0, 1] -> scaled condition latent (B, Cc, h, w), the posterior mode."""
        pixels = (sketch * 2.0 - 1.0).to(device=self._execution_device, dtype=self.cond_vae.dtype)
        return scale_latents(self.cond_vae, self.cond_vae.encode(pixels).latent_dist.mode())

    # Adapted from diffusers.pipelines.stable_diffusion.StableDiffusionPipeline.prepare_latents
    def prepare_latents(
        self,
        batch_size: int,
        height: int,
        width: int,
        dtype: torch.dtype,
        device: torch.device,
        generator: torch.Generator | list[torch.Generator] | None,
        latents: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Initial noise (B, C, h, w) from `randn_tensor`, scaled by the scheduler's init sigma."""
        shape = (
            batch_size,
            self.vae.config.latent_channels,
            height // self.vae_scale_factor,
            width // self.vae_scale_factor,
        )
        return initial_noise(shape, self.scheduler, generator, latents, dtype, device)

    def predict_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output for one denoising step: z_t and the condition latent concatenated."""
        model_input = concat_condition(self.scheduler.scale_model_input(latents, t), cond_latents)
        return self.unet(model_input.to(self.unet.dtype), t).sample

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

    @property
    def num_timesteps(self) -> int:
        return self._num_timesteps

    # Adapted from diffusers.pipelines.stable_diffusion.StableDiffusionPipeline.__call__ (condition concatenated
    # to the latent instead of cross-attention text; no guidance)
    @torch.no_grad()
    def __call__(
        self,
        sketch: SketchInput | list[SketchInput] | None = None,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int = 50,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],  # noqa: B006 (diffusers' signature)
        cond_latents: torch.Tensor | None = None,
    ) -> SketchConditionedLDMPipelineOutput | SketchToStreamPipelineOutput | tuple:
        r"""Generate one target per sketch.

        Args:
            sketch: path, PIL image, array or tensor, or a list (see `smoke_video.pipelines.sketch_input`).
            cond_latents: instead of `sketch`, an already-encoded condition `(B, Cc, h, w)` (`encode_condition` of a
                normalised sketch), as diffusers pipelines take `prompt_embeds`: no sketch rules run again.
            height, width: output size in pixels; default the condition latents' size, else the U-Net's.
            num_inference_steps: denoising steps. eta: DDIM η (ignored by other schedulers).
            generator: a `torch.Generator` (or one per sketch) for reproducible sampling.
            latents: initial noise (B, C, h, w) instead of sampling it.
            output_type: "pil", "np", "pt" or "latent". return_dict: return the output dataclass, else a tuple.
            callback_on_step_end: `fn(pipe, step, timestep, tensors) -> dict`, may replace "latents".
        """
        # 1. Check inputs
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
            cond_latents = self.encode_condition(load_sketch(sketch, height, width))  # (B, Cc, h, w)
        cond_latents = cond_latents.to(device)
        batch_size = cond_latents.shape[0]

        # 3. Timesteps
        self.scheduler.set_timesteps(num_inference_steps, device=device)
        timesteps = self.scheduler.timesteps
        self._num_timesteps = len(timesteps)

        # 4. Initial latents
        latents = self.prepare_latents(batch_size, height, width, cond_latents.dtype, device, generator, latents)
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


class SketchToStreamPipeline(SketchConditionedLDMPipeline):
    r"""Sketch -> physical stream function ψ and its rainbow image (Dissertation Sec. 7.1.4, the ψ generator).

    Sketch guidance: classifier-free guidance (Ho & Salimans 2022) with the blank sketch as the unconditional
    input, ε̂ = ε̂(blank) + w (ε̂(sketch) − ε̂(blank)), so w > 1 follows the strokes more closely than the plain
    conditional sample (the image guidance of InstructPix2Pix, with the sketch as the image). It needs a U-Net
    trained on blank sketches too (`train_sketch_ldm --task stream --condition_dropout p`); a U-Net trained without
    them has never seen a blank sketch, and its w > 1 output means nothing.

    Args:
        sampling_guidance_scale (`float`, default 1 = none): the sketch guidance a call uses when it names none,
            recorded in `model_index.json` by the training script (`--sampling_guidance_scale`), as the first-frame
            stage records its prompt guidance.
    """

    def __init__(
        self,
        cond_vae: AutoencoderKL,
        vae: StreamFunctionAutoencoderKL,
        unet: UNet2DModel,
        scheduler: SchedulerMixin,
        sampling_guidance_scale: float = 1.0,
    ):
        super().__init__(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)
        check_guidance_scale(sampling_guidance_scale, "sampling_guidance_scale")
        self.register_to_config(sampling_guidance_scale=float(sampling_guidance_scale))
        self._blank_latents: torch.Tensor | None = None  # during a guided call: E_s(blank sketch), (B, Cc, h, w)

    def blank_condition(self, like: torch.Tensor) -> torch.Tensor:
        """E_s of the blank sketch (no strokes), broadcast like `like` (B, Cc, h, w): the unconditional input."""
        scale = self.vae_scale_factor
        blank = torch.zeros(1, 1, like.shape[-2] * scale, like.shape[-1] * scale)
        return self.encode_condition(blank).to(like).expand_as(like)

    def predict_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output; sketch-guided against the blank sketch when guidance_scale > 1."""
        if not self.do_classifier_free_guidance:
            return super().predict_noise(latents, t, cond_latents)
        if self._blank_latents is None:  # once per call: E_s(blank sketch) at this call's size and batch
            self._blank_latents = self.blank_condition(cond_latents)
        both = torch.cat([self._blank_latents, cond_latents])
        unconditional, conditional = super().predict_noise(torch.cat([latents] * 2), t, both).chunk(2)
        return unconditional + self.guidance_scale * (conditional - unconditional)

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
    ) -> SketchToStreamPipelineOutput | tuple:
        r"""Generate one ψ per sketch: the base call's arguments (see `SketchConditionedLDMPipeline.__call__`) and

        guidance_scale: sketch guidance against the blank sketch (1 = none); None: the pipeline's
            `sampling_guidance_scale` (its training's record, 1 for an untrained stage).
        """
        if guidance_scale is None:
            guidance_scale = self.config.sampling_guidance_scale
        check_guidance_scale(guidance_scale, "guidance_scale")
        self._guidance_scale = float(guidance_scale)  # the blank condition is encoded at the first guided step
        try:
            return super().__call__(
                sketch,
                height=height,
                width=width,
                num_inference_steps=num_inference_steps,
                eta=eta,
                generator=generator,
                latents=latents,
                output_type=output_type,
                return_dict=return_dict,
                callback_on_step_end=callback_on_step_end,
                callback_on_step_end_tensor_inputs=callback_on_step_end_tensor_inputs,
                cond_latents=cond_latents,
            )
        finally:
            self._blank_latents = None
            self._guidance_scale = 1.0

    def postprocess(self, sample: torch.Tensor, output_type: str) -> SketchToStreamPipelineOutput:
        psi = self.vae.denormalize_psi(sample.float())  # (B, 1, H, W), physical units
        rgb = psi_to_rgb(psi)  # (B, 3, H, W) in [0, 1], on psi's device
        if output_type == "pt":
            return SketchToStreamPipelineOutput(psi=psi, psi_image=rgb)
        images = self.image_processor.pt_to_numpy(rgb)  # (B, H, W, 3)
        psi_np = psi[:, 0].cpu().numpy()  # (B, H, W)
        if output_type == "pil":
            return SketchToStreamPipelineOutput(psi=psi_np, psi_image=self.image_processor.numpy_to_pil(images))
        return SketchToStreamPipelineOutput(psi=psi_np, psi_image=images)

    def latent_output(self, latents: torch.Tensor) -> SketchToStreamPipelineOutput:
        return SketchToStreamPipelineOutput(psi=None, psi_image=None, latents=latents)


def tokenize_prompts(tokenizer: CLIPTokenizer, prompts: list[str]) -> torch.Tensor:
    """Prompts -> token ids (B, model_max_length), padded and truncated (training tokenizes the same way)."""
    return tokenizer(
        prompts, padding="max_length", max_length=tokenizer.model_max_length, truncation=True, return_tensors="pt"
    ).input_ids


def pooled_prompt_embeds(text_encoder: CLIPTextModelWithProjection, input_ids: torch.Tensor) -> torch.Tensor:
    """Token ids (B, L) -> the projected pooled CLIP embedding (B, projection_dim): the first-frame U-Net's input."""
    return text_encoder(input_ids).text_embeds


DEFAULT_NUM_INFERENCE_STEPS = 50  # a first-frame call's steps when neither it nor the pipeline's config names any


def check_guidance_scale(value: Any, name: str) -> None:
    """A classifier-free guidance weight is a finite number >= 0 (1 = none)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")


def check_num_inference_steps(value: Any, name: str) -> None:
    """A recorded number of denoising steps is None (the call's default) or an int >= 1."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"{name}: expected None or an integer >= 1, got {value!r}")


class SketchToFirstFramePipeline(SketchConditionedLDMPipeline):
    r"""Masked sketch + prompt -> first smoke frame (Dissertation Sec. 7.1.2, 7.1.4, the first-frame generator).

    Args:
        cond_vae ([`AutoencoderKL`]): encodes the masked sketch into the condition latent.
        vae ([`AutoencoderKL`]): encodes/decodes the 3-channel smoke frame.
        text_encoder ([`CLIPTextModelWithProjection`]): the prompt -> projected pooled embedding, `projection_dim` =
            the U-Net's time-embedding width.
        tokenizer ([`CLIPTokenizer`]): the text encoder's tokenizer.
        unet ([`UNet2DModel`]): `class_embed_type="identity"`; in_channels = vae + cond_vae latent channels.
        scheduler ([`SchedulerMixin`]): any diffusers scheduler.
        sampling_guidance_scale (`float`, default 1): the classifier-free guidance a call uses when it names none;
            recorded in `model_index.json` by the training script (`--sampling_guidance_scale`), like SDXL's
            `force_zeros_for_empty_prompt`, since the best value belongs to the trained weights.
        sampling_num_inference_steps (`int`, optional): the denoising steps a call uses when it names none (None: 50);
            recorded by the training script (`--sampling_num_inference_steps`) with the same reasoning: an ancestral
            sampler (DDPMScheduler) keeps the prompt's colour better with more steps on the shipped weights.
    """

    model_cpu_offload_seq = "text_encoder->cond_vae->unet->vae"

    def __init__(
        self,
        cond_vae: AutoencoderKL,
        vae: AutoencoderKL,
        text_encoder: CLIPTextModelWithProjection,
        tokenizer: CLIPTokenizer,
        unet: UNet2DModel,
        scheduler: SchedulerMixin,
        sampling_guidance_scale: float = 1.0,
        sampling_num_inference_steps: int | None = None,
    ):
        super().__init__(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)
        self.register_modules(text_encoder=text_encoder, tokenizer=tokenizer)
        check_guidance_scale(sampling_guidance_scale, "sampling_guidance_scale")
        check_num_inference_steps(sampling_num_inference_steps, "sampling_num_inference_steps")
        self.register_to_config(
            sampling_guidance_scale=float(sampling_guidance_scale),
            sampling_num_inference_steps=sampling_num_inference_steps,
        )
        self._prompt_embeds: torch.Tensor | None = None  # during a call: (B, P), or (2B, P) [negative, positive]

    def check_prompt_inputs(
        self,
        prompt: str | list[str] | None,
        prompt_embeds: torch.Tensor | None,
        negative_prompt: str | list[str] | None,
        negative_prompt_embeds: torch.Tensor | None,
        guidance_scale: float,
        batch_size: int,
    ) -> None:
        """Raise a ValueError saying what was expected and what came in."""
        if (prompt is None) == (prompt_embeds is None):
            raise ValueError(
                "prompt / prompt_embeds: expected exactly one of them, got "
                + ("both" if prompt is not None else "neither")
            )
        if negative_prompt is not None and negative_prompt_embeds is not None:
            raise ValueError("negative_prompt / negative_prompt_embeds: expected at most one of them, got both")
        if self.unet.config.class_embed_type != "identity":
            raise ValueError(
                f"unet.class_embed_type: expected 'identity' (the prompt embedding is added to the time embedding), "
                f"got {self.unet.config.class_embed_type!r}"
            )
        width = self.unet.time_embedding.linear_2.out_features
        if self.text_encoder.config.projection_dim != width:
            raise ValueError(
                f"text_encoder.projection_dim: expected the U-Net's time-embedding width {width}, "
                f"got {self.text_encoder.config.projection_dim}"
            )
        for name, text in (("prompt", prompt), ("negative_prompt", negative_prompt)):
            if text is None or isinstance(text, str):
                continue
            if not (isinstance(text, (list, tuple)) and all(isinstance(t, str) for t in text)):
                raise ValueError(f"{name}: expected a string or a list of strings, got {type(text).__name__}")
            if len(text) not in (1, batch_size):
                raise ValueError(f"{name}: expected 1 or {batch_size} prompts (one per sketch), got {len(text)}")
        for name, embeds in (("prompt_embeds", prompt_embeds), ("negative_prompt_embeds", negative_prompt_embeds)):
            if embeds is None:
                continue
            if not (isinstance(embeds, torch.Tensor) and embeds.ndim == 2 and embeds.shape[1] == width):
                got = tuple(embeds.shape) if isinstance(embeds, torch.Tensor) else type(embeds).__name__
                raise ValueError(f"{name}: expected (B, {width}) (`encode_prompt`'s output), got {got}")
            if embeds.shape[0] not in (1, batch_size):
                raise ValueError(f"{name}: expected 1 or {batch_size} rows (one per sketch), got {embeds.shape[0]}")
        check_guidance_scale(guidance_scale, "guidance_scale")

    def encode_prompt(
        self,
        prompt: str | list[str] | None,
        batch_size: int,
        device: torch.device,
        do_classifier_free_guidance: bool,
        negative_prompt: str | list[str] | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(prompt_embeds (B, P), negative_prompt_embeds (B, P) or None without guidance); the negative default is the
        empty prompt (what prompt dropout trains as "no prompt")."""

        def encode(texts: str | list[str]) -> torch.Tensor:
            texts = [texts] if isinstance(texts, str) else list(texts)
            input_ids = tokenize_prompts(self.tokenizer, texts).to(self.text_encoder.device)
            return pooled_prompt_embeds(self.text_encoder, input_ids)

        if prompt_embeds is None:
            prompt_embeds = encode(prompt)
        prompt_embeds = prompt_embeds.to(device=device, dtype=self.unet.dtype).expand(batch_size, -1)
        if not do_classifier_free_guidance:
            return prompt_embeds, None
        if negative_prompt_embeds is None:
            negative_prompt_embeds = encode("" if negative_prompt is None else negative_prompt)
        negative_prompt_embeds = negative_prompt_embeds.to(device=device, dtype=self.unet.dtype)
        return prompt_embeds, negative_prompt_embeds.expand(batch_size, -1)

    def predict_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output with the prompt embedding; guided (Ho & Salimans 2022) when guidance_scale > 1."""
        model_input = concat_condition(self.scheduler.scale_model_input(latents, t), cond_latents).to(self.unet.dtype)
        if not self.do_classifier_free_guidance:
            return self.unet(model_input, t, class_labels=self._prompt_embeds).sample
        negative, positive = self.unet(torch.cat([model_input] * 2), t, class_labels=self._prompt_embeds).sample.chunk(
            2
        )
        return negative + self.guidance_scale * (positive - negative)

    @torch.no_grad()
    def __call__(
        self,
        masked_sketch: SketchInput | list[SketchInput] | None = None,
        prompt: str | list[str] | None = None,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int | None = None,
        guidance_scale: float | None = None,
        negative_prompt: str | list[str] | None = None,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],  # noqa: B006 (diffusers' signature)
        cond_latents: torch.Tensor | None = None,
    ) -> SketchConditionedLDMPipelineOutput | tuple:
        r"""Generate one first frame per masked sketch, in the colours the prompt names.

        Args:
            masked_sketch: path, PIL image, array or tensor, or a list (see `smoke_video.pipelines.sketch_input`);
                or `cond_latents`, already encoded (`encode_condition`).
            prompt: a string (every sketch) or one per sketch; or `prompt_embeds` (B or 1, P), already encoded
                (`encode_prompt`), as diffusers pipelines take them.
            guidance_scale: classifier-free guidance weight; > 1 also runs the U-Net on `negative_prompt` (default the
                empty prompt, or `negative_prompt_embeds`). Meaningful for a U-Net trained with prompt dropout.
                None: the pipeline's `sampling_guidance_scale` (1 unless its training recorded another).
            num_inference_steps: None: the pipeline's `sampling_num_inference_steps`, or 50 if it records none.
            The rest as in [`SketchConditionedLDMPipeline.__call__`].
        """
        # 1. Check inputs; the condition first (it sets the batch size), then the prompt
        if num_inference_steps is None:
            num_inference_steps = self.config.sampling_num_inference_steps or DEFAULT_NUM_INFERENCE_STEPS
        height, width = self.resolve_size(height, width, cond_latents)
        self.check_inputs(
            height,
            width,
            num_inference_steps,
            output_type,
            latents,
            callback_on_step_end_tensor_inputs,
            sketch=masked_sketch,
            cond_latents=cond_latents,
        )
        if cond_latents is None:
            cond_latents = self.encode_condition(load_sketch(masked_sketch, height, width, name="masked_sketch"))
        batch_size = cond_latents.shape[0]
        if guidance_scale is None:
            guidance_scale = self.config.sampling_guidance_scale
        self.check_prompt_inputs(
            prompt, prompt_embeds, negative_prompt, negative_prompt_embeds, guidance_scale, batch_size
        )

        # 2. Encode the prompt (negative first, as diffusers concatenates them)
        self._guidance_scale = float(guidance_scale)
        positive, negative = self.encode_prompt(
            prompt,
            batch_size,
            self._execution_device,
            self.do_classifier_free_guidance,
            negative_prompt,
            prompt_embeds,
            negative_prompt_embeds,
        )
        self._prompt_embeds = positive if negative is None else torch.cat([negative, positive])

        # 3. Denoise and decode (the base loop, with `predict_noise` above)
        try:
            return super().__call__(
                height=height,
                width=width,
                num_inference_steps=num_inference_steps,
                eta=eta,
                generator=generator,
                latents=latents,
                output_type=output_type,
                return_dict=return_dict,
                callback_on_step_end=callback_on_step_end,
                callback_on_step_end_tensor_inputs=callback_on_step_end_tensor_inputs,
                cond_latents=cond_latents,
            )
        finally:
            self._prompt_embeds = None
