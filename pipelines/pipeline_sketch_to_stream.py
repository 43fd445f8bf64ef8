"""Sketch -> physical stream function ψ and its rainbow image: the first stage of `SmokeVideoPipeline`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import PIL.Image
import torch
from diffusers import AutoencoderKL, UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils import BaseOutput

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import (
    SketchConditionedLDMPipeline,
    check_guidance_scale,
)
from smoke_video.psi_image_torch import psi_to_rgb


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


class SketchToStreamPipeline(SketchConditionedLDMPipeline):
    r"""Sketch -> physical stream function ψ and its rainbow image (Dissertation Sec. 7.1.4, the ψ generator).

    Sketch guidance (the base pipeline's `guidance_scale`): classifier-free guidance (Ho & Salimans 2022) with the
    blank sketch as the unconditional input, ε̂ = ε̂(blank) + w (ε̂(sketch) − ε̂(blank)), so w > 1 follows the
    strokes more closely than the plain conditional sample (the image guidance of InstructPix2Pix, with the sketch
    as the image). It needs a U-Net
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
