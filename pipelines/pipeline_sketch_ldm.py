"""Condition-concatenated latent diffusion: sketch -> ψ and masked sketch -> first frame.

One algorithm (Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6; Rombach et al. 2022): the sketch is
encoded by its own autoencoder E_s into a condition latent c, concatenated to the noisy
target latent z_t along channels, and a `UNet2DModel` denoises z_t with any diffusers
scheduler (DDIM by default); the target autoencoder decodes the result.
`SketchToStreamPipeline` decodes with a `StreamFunctionAutoencoderKL` and returns physical ψ
and its rainbow image; `SketchToFirstFramePipeline` returns the first smoke frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import PIL.Image
import torch
from diffusers import AutoencoderKL, DiffusionPipeline, UNet2DModel
from diffusers.image_processor import VaeImageProcessor
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils import BaseOutput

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
from smoke_video.psi_image import psi_to_condition_rgb


OUTPUT_TYPES = ("pil", "np", "pt", "latent")


@dataclass
class SketchConditionedLDMPipelineOutput(BaseOutput):
    """images: list of PIL images, (B, H, W, C) float array in [0, 1], (B, C, H, W) tensor in [0, 1], or latents."""

    images: list[PIL.Image.Image] | np.ndarray | torch.Tensor


@dataclass
class SketchToStreamPipelineOutput(BaseOutput):
    """psi: physical ψ, (B, H, W) array ("pil"/"np"), (B, 1, H, W) tensor ("pt") or the latents ("latent").

    psi_image: its rainbow colormap (red = +, blue = -, per-sample max |ψ|) as PIL images, a (B, H, W, 3)
    float array in [0, 1], or a (B, 3, H, W) tensor in [0, 1]; None for "latent".
    """

    psi: np.ndarray | torch.Tensor
    psi_image: list[PIL.Image.Image] | np.ndarray | torch.Tensor | None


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

    @property
    def default_size(self) -> tuple[int, int]:
        """(height, width) the U-Net was configured for, in pixels."""
        size = self.unet.config.sample_size
        h, w = (size, size) if isinstance(size, int) else tuple(size)
        return h * self.vae_scale_factor, w * self.vae_scale_factor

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
    ) -> None:
        """Raise a ValueError saying what was expected and what came in."""
        m = self.size_multiple
        if not (isinstance(height, int) and isinstance(width, int) and height > 0 and width > 0):
            raise ValueError(f"expected positive integer height and width, got {height!r} x {width!r}")
        if height % m or width % m:
            raise ValueError(
                f"expected height and width divisible by {m} (VAE x U-Net downsampling), got {height} x {width}"
            )
        if not isinstance(num_inference_steps, int) or num_inference_steps < 1:
            raise ValueError(f"expected num_inference_steps >= 1, got {num_inference_steps!r}")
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
        sketch: SketchInput | list[SketchInput],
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
    ):
        r"""Generate one target per sketch.

        Args:
            sketch: path, PIL image, array or tensor, or a list (see `smoke_video.pipelines.sketch_input`).
            height, width: output size in pixels; default the U-Net's configured size.
            num_inference_steps: denoising steps. eta: DDIM η (ignored by other schedulers).
            generator: a `torch.Generator` (or one per sketch) for reproducible sampling.
            latents: initial noise (B, C, h, w) instead of sampling it.
            output_type: "pil", "np", "pt" or "latent". return_dict: return the output dataclass, else a tuple.
            callback_on_step_end: `fn(pipe, step, timestep, tensors) -> dict`, may replace "latents".
        """
        # 1. Check inputs
        default_h, default_w = self.default_size
        height = default_h if height is None else height
        width = default_w if width is None else width
        self.check_inputs(height, width, num_inference_steps, output_type, latents, callback_on_step_end_tensor_inputs)
        device = self._execution_device

        # 2. Normalise the sketch and encode it
        condition = load_sketch(sketch, height, width)  # (B, 1, H, W)
        batch_size = condition.shape[0]
        cond_latents = self.encode_condition(condition)  # (B, Cc, h, w)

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
                model_input = concat_condition(self.scheduler.scale_model_input(latents, t), cond_latents)
                model_output = self.unet(model_input.to(self.unet.dtype), t).sample
                latents = self.scheduler.step(model_output, t, latents, **step_kwargs).prev_sample
                if callback_on_step_end is not None:
                    step_tensors = {"latents": latents, "cond_latents": cond_latents}
                    callback_kwargs = {k: step_tensors[k] for k in callback_on_step_end_tensor_inputs}
                    callback_outputs = callback_on_step_end(self, i, t, callback_kwargs)
                    latents = callback_outputs.pop("latents", latents)
                progress_bar.update()

        # 6. Decode and post-process
        output = (
            self.latent_output(latents)
            if output_type == "latent"
            else self.postprocess(self.decode_latents(latents), output_type)
        )

        # 7. Offload
        self.maybe_free_model_hooks()
        return output if return_dict else output.to_tuple()


class SketchToStreamPipeline(SketchConditionedLDMPipeline):
    r"""Sketch -> physical stream function ψ and its rainbow image (Dissertation Sec. 7.1.4, the ψ generator)."""

    def __init__(
        self, cond_vae: AutoencoderKL, vae: StreamFunctionAutoencoderKL, unet: UNet2DModel, scheduler: SchedulerMixin
    ):
        super().__init__(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)

    def postprocess(self, sample: torch.Tensor, output_type: str) -> SketchToStreamPipelineOutput:
        psi = self.vae.denormalize_psi(sample.float())[:, 0].cpu().numpy()  # (B, H, W), physical units
        rgb = psi_to_condition_rgb(psi)  # (B, H, W, 3) uint8, each by its own max |ψ| (the OMCM's rule)
        if output_type == "pil":
            return SketchToStreamPipelineOutput(psi=psi, psi_image=[PIL.Image.fromarray(im) for im in rgb])
        if output_type == "np":
            return SketchToStreamPipelineOutput(psi=psi, psi_image=rgb.astype(np.float32) / 255.0)
        psi_pt = torch.from_numpy(psi)[:, None]  # (B, 1, H, W)
        rgb_pt = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255.0  # (B, 3, H, W)
        return SketchToStreamPipelineOutput(psi=psi_pt, psi_image=rgb_pt)

    def latent_output(self, latents: torch.Tensor) -> SketchToStreamPipelineOutput:
        return SketchToStreamPipelineOutput(psi=latents, psi_image=None)


class SketchToFirstFramePipeline(SketchConditionedLDMPipeline):
    r"""Masked sketch -> first smoke frame (Dissertation Sec. 7.1.2, 7.1.4, the first-frame generator)."""
