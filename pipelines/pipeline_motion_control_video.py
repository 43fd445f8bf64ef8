"""Prompt + first frame + ψ colour maps -> smoke video: AnimateDiff with MotionCtrl's OMCM (dissertation §7.1.3).

Modelled on diffusers' `AnimateDiffPipeline`. `SmokeVideoPipeline` composes this pipeline; its public names
(`MotionControlVideoPipeline`, `__call__` arguments, `from_sd15`) are stable.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import AutoencoderKL, DiffusionPipeline, MotionAdapter, UNet2DConditionModel
from diffusers.pipelines.animatediff.pipeline_output import AnimateDiffPipelineOutput
from diffusers.schedulers import DDIMScheduler, KarrasDiffusionSchedulers
from diffusers.video_processor import VideoProcessor
from transformers import CLIPTextModel, CLIPTokenizer

from smoke_video import budget
from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import (
    MOTION_CONTROL_TIMESTEP_THRESHOLD,
    UNetMotionControlModel,
    default_noise_correlation,
)
from smoke_video.pipelines.latents import (
    encode_video_frames,
    extra_step_kwargs,
    initial_noise,
    latent_flow,
    mixed_video_noise,
    scale_latents,
    unscale_latents,
    warped_video_noise,
)
from smoke_video.pipelines.pipeline_folder import CustomPipelineFolderMixin
from smoke_video.pipelines.presets import ANIMATEDIFF_DDIM_SETTINGS
from smoke_video.pipelines.video_input import resize_images, rgb_to_tensor
from smoke_video.provenance import Provenance
from smoke_video.psi_advection import advect_image, flow_from_psi
from smoke_video.sim.video_guide import PhysicsGuideSettings, physics_guide_frames
from smoke_video.text import warn_if_truncated


MAX_GUIDANCE_SCALE = 100.0  # classifier-free guidance; typical values are 1-15
MAX_MOTION_SCALE = 100.0  # OMCM feature multiplier; 1 is the trained scale


class MotionControlVideoPipeline(CustomPipelineFolderMixin, DiffusionPipeline):
    r"""Text + first frame + ψ image(s) -> video, with `UNetMotionControlModel` and the OMCM `MotionControlAdapter`.

    Components: `vae` (`AutoencoderKL`, smoke frames), `text_encoder` (`CLIPTextModel`), `tokenizer`
    (`CLIPTokenizer`), `unet` (`UNetMotionControlModel`), `motion_control_adapter` (`MotionControlAdapter`; its
    `downscale_factor` must equal the VAE's scale factor), `scheduler` (any diffusers scheduler; DDIM by default
    in `from_sd15`). Returns `AnimateDiffPipelineOutput(frames=...)`: "np" `(B, F, H, W, 3)`, "pt"
    `(B, F, 3, H, W)` in [0, 1], "pil" lists of frames, "latent" `(B, C, F, h, w)`.
    """

    model_cpu_offload_seq = "text_encoder->motion_control_adapter->unet->vae"
    _callback_tensor_inputs = ["latents", "prompt_embeds"]

    def __init__(
        self,
        vae: AutoencoderKL,
        text_encoder: CLIPTextModel,
        tokenizer: CLIPTokenizer,
        unet: UNetMotionControlModel,
        motion_control_adapter: MotionControlAdapter,
        scheduler: KarrasDiffusionSchedulers,
    ):
        super().__init__()
        self.register_modules(
            vae=vae,
            text_encoder=text_encoder,
            tokenizer=tokenizer,
            unet=unet,
            motion_control_adapter=motion_control_adapter,
            scheduler=scheduler,
        )
        self.vae_scale_factor = 2 ** (len(self.vae.config.block_out_channels) - 1) if self.vae is not None else 8
        self.video_processor = VideoProcessor(do_resize=False, vae_scale_factor=self.vae_scale_factor)

    @classmethod
    def from_sd15(
        cls,
        sd_path: str | os.PathLike,
        motion_adapter_path: str | os.PathLike,
        motion_control_adapter_path: str | os.PathLike | None = None,
        omcm_config: dict | None = None,
        first_frame_conditioning: bool = True,
        motion_control_timestep_threshold: int = MOTION_CONTROL_TIMESTEP_THRESHOLD,
        torch_dtype: torch.dtype | None = None,
    ) -> "MotionControlVideoPipeline":
        """Build on a local SD1.5-layout folder (unet/vae/text_encoder/tokenizer/scheduler) + AnimateDiff adapter folder.

        The OMCM loads from `motion_control_adapter_path` when given, else is built (random weights) with the
        U-Net's channels, the VAE's scale factor and `omcm_config` overrides (e.g. `{"num_res_blocks": 1}`).
        """
        unet2d = UNet2DConditionModel.from_pretrained(sd_path, subfolder="unet", torch_dtype=torch_dtype)
        motion_adapter = MotionAdapter.from_pretrained(motion_adapter_path, torch_dtype=torch_dtype)
        unet = UNetMotionControlModel.from_unet2d(
            unet2d,
            motion_adapter,
            first_frame_conditioning=first_frame_conditioning,
            motion_control_timestep_threshold=motion_control_timestep_threshold,
        )
        del unet2d, motion_adapter
        vae = AutoencoderKL.from_pretrained(sd_path, subfolder="vae", torch_dtype=torch_dtype)
        text_encoder = CLIPTextModel.from_pretrained(sd_path, subfolder="text_encoder", torch_dtype=torch_dtype)
        tokenizer = CLIPTokenizer.from_pretrained(sd_path, subfolder="tokenizer")
        # AnimateDiff's recommended sampler settings on SD1.5's training schedule.
        scheduler = DDIMScheduler.from_pretrained(sd_path, subfolder="scheduler", **ANIMATEDIFF_DDIM_SETTINGS)
        if motion_control_adapter_path is not None:
            adapter = MotionControlAdapter.from_pretrained(motion_control_adapter_path, torch_dtype=torch_dtype)
        else:
            config = {
                "channels": list(unet.config.block_out_channels),
                "downscale_factor": 2 ** (len(vae.config.block_out_channels) - 1),
                **(omcm_config or {}),
            }
            adapter = MotionControlAdapter(**config)
            if torch_dtype is not None:
                adapter = adapter.to(torch_dtype)
        pipe = cls(vae, text_encoder, tokenizer, unet, adapter, scheduler)
        details = {"path": os.fspath(sd_path), "motion_adapter": os.fspath(motion_adapter_path)}
        if motion_control_adapter_path is None:
            details["random_components"] = ["motion_control_adapter"]  # built, not loaded: it needs training
        else:
            details["motion_control_adapter"] = os.fspath(motion_control_adapter_path)
        pipe.provenance = Provenance("user-folder", details)
        return pipe

    @property
    def guidance_scale(self) -> float:
        return self._guidance_scale

    @property
    def do_classifier_free_guidance(self) -> bool:
        return self._guidance_scale > 1.0

    @property
    def num_timesteps(self) -> int:
        return self._num_timesteps

    # Adapted from diffusers.pipelines.animatediff.pipeline_animatediff.AnimateDiffPipeline.check_inputs
    def check_inputs(
        self,
        prompt: str | list[str],
        negative_prompt: str | list[str] | None,
        num_frames: int,
        height: int,
        width: int,
        num_inference_steps: int,
        output_type: str,
        latents: torch.Tensor | None,
        callback_on_step_end_tensor_inputs: list[str],
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
    ) -> None:
        """Validate the call's arguments at the boundary (raise a ValueError saying what was expected and got)."""
        if (prompt is None) == (prompt_embeds is None):
            raise ValueError(
                "prompt / prompt_embeds: expected exactly one of them, got "
                + ("both" if prompt is not None else "neither")
            )
        if prompt_embeds is not None:
            dim = self.text_encoder.config.hidden_size
            if (
                not isinstance(prompt_embeds, torch.Tensor)
                or prompt_embeds.ndim != 3
                or prompt_embeds.shape[-1] != dim
            ):
                shape = tuple(prompt_embeds.shape) if isinstance(prompt_embeds, torch.Tensor) else prompt_embeds
                raise ValueError(f"prompt_embeds: expected a (B, L, {dim}) tensor, got {shape!r}")
            batch_size = prompt_embeds.shape[0]
        elif isinstance(prompt, str):
            batch_size = 1
        elif isinstance(prompt, (list, tuple)) and prompt and all(isinstance(p, str) for p in prompt):
            batch_size = len(prompt)
        else:
            raise ValueError(f"prompt: expected a string or a non-empty list of strings, got {prompt!r}")
        if negative_prompt is not None and negative_prompt_embeds is not None:
            raise ValueError("negative_prompt / negative_prompt_embeds: expected at most one of them, got both")
        if negative_prompt_embeds is not None and (
            prompt_embeds is None or tuple(negative_prompt_embeds.shape) != tuple(prompt_embeds.shape)
        ):
            expected = "prompt_embeds' shape " + (
                str(tuple(prompt_embeds.shape)) if prompt_embeds is not None else "(with prompt_embeds)"
            )
            raise ValueError(f"negative_prompt_embeds: expected {expected}, got {tuple(negative_prompt_embeds.shape)}")
        if negative_prompt is not None and not isinstance(negative_prompt, str):
            if not isinstance(negative_prompt, (list, tuple)) or len(negative_prompt) != batch_size:
                raise ValueError(
                    f"negative_prompt: expected a string or a list of {batch_size} strings (one per prompt), "
                    f"got {negative_prompt!r}"
                )
        max_frames = self.unet.config.motion_max_seq_length
        if not isinstance(num_frames, int) or not 1 <= num_frames <= max_frames:
            raise ValueError(f"num_frames: expected an integer in [1, {max_frames}], got {num_frames!r}")
        if not isinstance(num_inference_steps, int) or num_inference_steps < 1:
            raise ValueError(f"num_inference_steps: expected an integer >= 1, got {num_inference_steps!r}")
        # Only the VAE constrains the size: `UNetMotionModel.forward` passes the skip sizes to its upsamplers when
        # the latent is not a multiple of 2**num_upsamplers, and the OMCM's stages round up (ceil) exactly like
        # the U-Net's stride-2 downsamplers, so e.g. 40x40 (latent 5x5) runs; tested.
        s = self.vae_scale_factor
        if height < s or width < s or height % s or width % s:
            raise ValueError(
                f"height/width: expected positive multiples of {s} (the VAE's scale), got {height}x{width}"
            )
        if output_type not in ("pil", "np", "pt", "latent"):
            raise ValueError(f"output_type: expected 'pil', 'np', 'pt' or 'latent', got {output_type!r}")
        if self.motion_control_adapter.config.downscale_factor != s:
            raise ValueError(
                f"motion_control_adapter: expected downscale_factor {s} (the VAE's scale), "
                f"got {self.motion_control_adapter.config.downscale_factor}"
            )
        if latents is not None:
            expected = (batch_size, self.unet.config.out_channels, num_frames, height // s, width // s)
            if tuple(latents.shape) != expected:
                raise ValueError(f"latents: expected shape {expected}, got {tuple(latents.shape)}")
            if not bool(torch.isfinite(latents).all()):
                raise ValueError("latents: expected finite values, got NaN or inf")
        unknown = [k for k in callback_on_step_end_tensor_inputs if k not in self._callback_tensor_inputs]
        if unknown:
            raise ValueError(
                f"callback_on_step_end_tensor_inputs: expected a subset of {self._callback_tensor_inputs}, got {unknown}"
            )

    def check_scales(
        self,
        guidance_scale: float,
        motion_scale: float,
        motion_control_timestep_threshold: int | None,
        num_inference_steps: int,
        eta: float = 0.0,
        decode_chunk_size: int = 16,
    ) -> None:
        """Numbers that run without error but would give garbage (NaN guidance, inf features) or never finish."""
        for name, value, bound in (
            ("guidance_scale", guidance_scale, MAX_GUIDANCE_SCALE),
            ("motion_scale", motion_scale, MAX_MOTION_SCALE),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name}: expected a finite number, got {value!r}")
            if not -bound <= value <= bound if name == "motion_scale" else not 0 <= value <= bound:
                wanted = f"[-{bound}, {bound}]" if name == "motion_scale" else f"[0, {bound}]"
                raise ValueError(f"{name}: expected a number in {wanted}, got {value!r}")
        steps = self.scheduler.config.get("num_train_timesteps", 1000)
        if isinstance(num_inference_steps, int) and num_inference_steps > steps:
            raise ValueError(
                f"num_inference_steps: expected at most the scheduler's {steps} training timesteps, got {num_inference_steps}"
            )
        threshold = motion_control_timestep_threshold
        if threshold is not None and (
            isinstance(threshold, bool) or not isinstance(threshold, int) or not 0 <= threshold <= steps
        ):
            raise ValueError(
                f"motion_control_timestep_threshold: expected an integer in [0, {steps}] or None, got {threshold!r}"
            )
        if isinstance(eta, bool) or not isinstance(eta, (int, float)) or not (math.isfinite(eta) and 0 <= eta <= 1):
            raise ValueError(f"eta: expected a number in [0, 1], got {eta!r}")
        if isinstance(decode_chunk_size, bool) or not isinstance(decode_chunk_size, int) or decode_chunk_size < 1:
            raise ValueError(f"decode_chunk_size: expected an integer >= 1, got {decode_chunk_size!r}")

    def activation_bytes(
        self, batch_size: int, num_frames: int, height: int, width: int, decode_chunk_size: int = 16, copies: int = 2
    ) -> tuple[float, str]:
        """Estimated peak activation memory of a call and what dominates it (`budget.full_resolution_bytes`):
        the VAE decoding `decode_chunk_size` frames at full resolution, or the U-Net's first level on all frames."""
        s = self.vae_scale_factor
        chunk = min(decode_chunk_size, batch_size * num_frames)
        decode = budget.full_resolution_bytes(chunk, self.vae.config.block_out_channels[0], height, width)
        unet = budget.full_resolution_bytes(
            copies * batch_size * num_frames, self.unet.config.block_out_channels[0], height // s, width // s
        )
        if decode >= unet:
            return decode, f"VAE decoding {chunk} frames of {height}x{width}"
        return unet, f"U-Net on {copies * batch_size * num_frames} latent frames of {height // s}x{width // s}"

    def check_memory(
        self, batch_size: int, num_frames: int, height: int, width: int, decode_chunk_size: int = 16, copies: int = 2
    ) -> None:
        """Refuse a size whose activations cannot fit in the execution device's free memory (with the estimate)."""
        needed, what = self.activation_bytes(batch_size, num_frames, height, width, decode_chunk_size, copies)
        device = self._execution_device
        available = torch.cuda.mem_get_info(device)[0] if device.type == "cuda" else budget.available_memory()
        try:
            budget.check_memory("height/width", needed, what, available)
        except budget.BudgetError as err:
            raise ValueError(f"{err}; use a smaller size, fewer frames or a smaller decode_chunk_size") from None

    # Adapted from diffusers.pipelines.stable_diffusion.StableDiffusionPipeline.encode_prompt (no LoRA/TI/clip_skip).
    def encode_prompt(
        self,
        prompt: str | list[str],
        device: torch.device,
        do_classifier_free_guidance: bool,
        negative_prompt: str | list[str] | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """CLIP text embeddings `(B, L, D)` of the prompts and, for guidance, of the negative prompts ("" if none).

        Given embeddings are used as they are (moved to `device`), as in diffusers' pipelines.
        """

        def embed(texts: list[str]) -> torch.Tensor:
            tokens = self.tokenizer(
                texts,
                padding="max_length",
                max_length=self.tokenizer.model_max_length,
                truncation=True,
                return_tensors="pt",
            )
            use_mask = getattr(self.text_encoder.config, "use_attention_mask", False)
            mask = tokens.attention_mask.to(device) if use_mask else None
            hidden = self.text_encoder(tokens.input_ids.to(device), attention_mask=mask)[0]
            return hidden.to(dtype=self.text_encoder.dtype, device=device)

        if prompt_embeds is None:
            prompts = [prompt] if isinstance(prompt, str) else list(prompt)
            warn_if_truncated(self.tokenizer, prompts)
            prompt_embeds = embed(prompts)
        prompt_embeds = prompt_embeds.to(dtype=self.text_encoder.dtype, device=device)
        batch = prompt_embeds.shape[0]
        if not do_classifier_free_guidance:
            return prompt_embeds, None
        if negative_prompt_embeds is None:
            if negative_prompt is None:
                negatives = [""] * batch
            elif isinstance(negative_prompt, str):
                negatives = [negative_prompt] * batch
            else:
                negatives = list(negative_prompt)
            warn_if_truncated(self.tokenizer, negatives, "negative_prompt")
            negative_prompt_embeds = embed(negatives)
        return prompt_embeds, negative_prompt_embeds.to(dtype=self.text_encoder.dtype, device=device)

    def prepare_first_frame(self, first_frame: Any, batch_size: int, height: int, width: int) -> torch.Tensor:
        """First frame (PIL / array / tensor, see `video_input`) -> `(B, 3, H, W)` float32 in [0, 1], on the CPU."""
        image = rgb_to_tensor(first_frame, "first_frame", sequence_axis="batch")
        image = image.unsqueeze(0) if image.ndim == 3 else image  # (N, 3, H, W)
        if image.ndim != 4 or image.shape[0] not in (1, batch_size):
            raise ValueError(
                f"first_frame: expected one image or {batch_size} (one per prompt), got shape {tuple(image.shape)}"
            )
        return resize_images(image, height, width).expand(batch_size, -1, -1, -1).float()

    def encode_first_frame(self, image: torch.Tensor, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """`prepare_first_frame`'s `(B, 3, H, W)` in [0, 1] -> scaled VAE latent means `(B, C, h, w)`."""
        image = (2.0 * image - 1.0).to(device=device, dtype=self.vae.dtype)
        latents = self.vae.encode(image).latent_dist.mode()  # the mean: a deterministic condition
        return scale_latents(self.vae, latents).to(dtype)

    def prepare_psi_field(self, psi: Any, batch_size: int, height: int, width: int) -> torch.Tensor:
        """The physical stream function(s) -> `(B, H, W)` float32 on the CPU, at the video's size.

        ψ is velocity x cells: resized to a grid k times finer, its values grow k-fold (flows in pixels are kept).
        """
        if psi is None:
            guide = getattr(self.unet.config, "first_frame_guide", "static")
            raise ValueError(
                f"psi: expected the stream function (B, H, W) for this call (the U-Net's "
                f"first_frame_guide={guide!r}, or noise_warp), got None"
            )
        field = torch.as_tensor(psi).detach().float().cpu()
        field = field[None] if field.ndim == 2 else field[:, 0] if field.ndim == 4 and field.shape[1] == 1 else field
        if field.ndim != 3 or field.shape[0] not in (1, batch_size) or not bool(torch.isfinite(field).all()):
            raise ValueError(
                f"psi: expected a finite stream function (B, H, W) with B in {{1, {batch_size}}}, got "
                f"{tuple(torch.as_tensor(psi).shape)}"
            )
        h, w = field.shape[-2:]
        if (h, w) != (height, width):
            if abs(height / h - width / w) > 0.01 * max(height / h, width / w):
                raise ValueError(f"psi: expected the video's aspect ratio, got {h}x{w} for a {height}x{width} video")
            field = F.interpolate(field[:, None], size=(height, width), mode="bilinear", align_corners=False)[:, 0]
            field = field * (height / h) * (width / w)
        return field.expand(batch_size, -1, -1)

    def physics_guide_settings(self) -> PhysicsGuideSettings:
        """The U-Net's recorded physics-guide settings (`physics_guide`; the defaults where none are recorded)."""
        return PhysicsGuideSettings.from_dict(dict(getattr(self.unet.config, "physics_guide", None) or {}))

    def pixels_per_frame(self) -> float:
        """Pixels a frame of the guide moves per unit of ψ's flow: the advected guide's `guide_frames_per_unit`, the
        physics guide's simulator steps per frame (dt = 1)."""
        if getattr(self.unet.config, "first_frame_guide", "static") == "physics":
            return float(self.physics_guide_settings().steps_per_frame)
        return float(getattr(self.unet.config, "guide_frames_per_unit", 1.0))

    def guide_frames(
        self, image: torch.Tensor, psi_field: torch.Tensor | None, num_frames: int, scale: float
    ) -> torch.Tensor:
        """The guide the U-Net was trained with, `(B, F, 3, H, W)` in [-1, 1] (frame 0 = the first frame):

        "static" (or `scale` 0): the first frame repeated; "advected": carried along `scale` x ψ's steady flow
        (`psi_advection`); "physics": its smoke simulated under the guidance of `scale` x ψ and buoyancy
        (`sim.video_guide`, the U-Net's `physics_guide` settings).
        """
        guide = getattr(self.unet.config, "first_frame_guide", "static")
        if guide == "static" or scale == 0.0:
            return (image * 2.0 - 1.0)[:, None].expand(-1, num_frames, -1, -1, -1)
        if guide == "advected":
            flow = flow_from_psi(psi_field)  # (B, H, W, 2)
            frames = advect_image(image * 2.0 - 1.0, flow, num_frames, self.pixels_per_frame() * float(scale))
            return frames.permute(0, 2, 1, 3, 4).clamp(-1.0, 1.0)  # (B, F, 3, H, W)
        settings = self.physics_guide_settings()
        videos = [
            physics_guide_frames(frame.permute(1, 2, 0).numpy(), field.numpy() * float(scale), num_frames, settings)
            for frame, field in zip(image, psi_field)
        ]  # each (F, H, W, 3) in [0, 1]
        return torch.from_numpy(np.stack(videos)).permute(0, 1, 4, 2, 3) * 2.0 - 1.0

    def prepare_psi_images(
        self, psi_images: Any, batch_size: int, num_frames: int, height: int, width: int, device: torch.device
    ) -> torch.Tensor:
        """ψ colour map(s) -> `(B, 3, F, H, W)` in [0, 1] with F = `num_frames`, or `(B, 3, H, W)`: one for all frames.

        An OMCM trained on sketches (`condition="sketch"`, one input channel) gets `(B, 1, F, H, W)`: gray inputs
        (one-channel tensors, 2-D arrays, PIL images) are taken as they are, RGB ones are averaged to gray.
        """
        channels = self.motion_control_adapter.config.in_channels
        if channels == 1 and isinstance(psi_images, torch.Tensor) and psi_images.ndim in (3, 4, 5):
            axis = 0 if psi_images.ndim == 3 else 1
            if psi_images.shape[axis] == 1:
                psi_images = psi_images.repeat_interleave(3, dim=axis)  # gray -> RGB for the shared input rules
        images = rgb_to_tensor(psi_images, "psi_images", sequence_axis="frames")
        if images.ndim == 3:  # (3, H, W): one image for every frame
            images = images[None, :, None]
        elif images.ndim == 4 and isinstance(psi_images, torch.Tensor):  # (B, 3, H, W)
            images = images[:, :, None]
        elif images.ndim == 4:  # (3, F, H, W) from an array or a list of PIL frames
            images = images[None]
        batch, _, frames = images.shape[:3]  # (B, 3, F, H, W)
        if frames not in (1, num_frames) or batch not in (1, batch_size):
            raise ValueError(
                f"psi_images: expected (B, 3, F, H, W) with B in {{1, {batch_size}}} and F in {{1, {num_frames}}}, "
                f"got {tuple(images.shape)}"
            )
        images = resize_images(images, height, width)
        if channels == 1:
            images = images.mean(dim=1, keepdim=True)  # (B, 1, F, H, W)
        images = images.expand(batch_size, -1, -1, -1, -1)
        images = images[:, :, 0] if frames == 1 else images  # one image for every frame: (B, C, H, W)
        return images.to(device=device, dtype=self.motion_control_adapter.dtype)

    # Adapted from diffusers.pipelines.animatediff.pipeline_animatediff.AnimateDiffPipeline.prepare_latents
    def prepare_latents(
        self,
        batch_size: int,
        num_frames: int,
        height: int,
        width: int,
        dtype: torch.dtype,
        device: torch.device,
        generator: torch.Generator | list[torch.Generator] | None,
        latents: torch.Tensor | None = None,
        noise_correlation: float = 0.0,
        flow: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Initial noise `(B, C, F, h, w)` from `generator` (frames correlated by `noise_correlation`, see
        `mixed_video_noise`; its shared part moved along `flow` (B, h, w, 2) latent cells per frame when given,
        `warped_video_noise`), scaled by the scheduler's `init_noise_sigma`."""
        s = self.vae_scale_factor
        shape = (batch_size, self.unet.config.out_channels, num_frames, height // s, width // s)
        if latents is None and noise_correlation > 0.0:
            if isinstance(generator, list) and len(generator) != batch_size:
                raise ValueError(f"generator: expected {batch_size} generators (one per sample), got {len(generator)}")
            if flow is not None:
                latents = warped_video_noise(shape, noise_correlation, flow, generator, device, dtype)
            else:
                latents = mixed_video_noise(shape, noise_correlation, generator, device, dtype)
        return initial_noise(shape, self.scheduler, generator, latents, dtype, device)

    # Adapted from diffusers.pipelines.animatediff.AnimateDiffPipeline.decode_latents
    def decode_latents(self, latents: torch.Tensor, decode_chunk_size: int = 16) -> torch.Tensor:
        """Latents `(B, C, F, h, w)` -> video `(B, 3, F, H, W)` in [-1, 1], decoded `decode_chunk_size` frames at once."""
        latents = unscale_latents(self.vae, latents)
        batch, channels, frames, height, width = latents.shape
        latents = latents.permute(0, 2, 1, 3, 4).reshape(batch * frames, channels, height, width)  # (B * F, C, h, w)
        chunks = [
            self.vae.decode(latents[i : i + decode_chunk_size].to(self.vae.dtype)).sample
            for i in range(0, latents.shape[0], decode_chunk_size)
        ]
        video = torch.cat(chunks)  # (B * F, 3, H, W)
        return video.reshape(batch, frames, *video.shape[1:]).permute(0, 2, 1, 3, 4).float()  # (B, 3, F, H, W)

    # Adapted from diffusers.pipelines.animatediff.pipeline_animatediff.AnimateDiffPipeline.__call__ (+ first frame,
    # + OMCM features; no IP-adapter, FreeInit or free noise)
    @torch.no_grad()
    def __call__(
        self,
        prompt: str | list[str] | None,
        first_frame: Any,
        psi_images: Any,
        num_frames: int = 16,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int = 25,
        guidance_scale: float = 7.5,
        negative_prompt: str | list[str] | None = None,
        motion_scale: float = 1.0,
        motion_control_timestep_threshold: int | None = None,
        noise_correlation: float | None = None,
        first_frame_replacement: bool = True,
        psi: Any = None,
        guide_scale: float | None = None,
        strength: float | None = None,
        noise_warp: bool | None = None,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        decode_chunk_size: int = 16,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
    ) -> AnimateDiffPipelineOutput | tuple:
        r"""Generate `num_frames` frames that start from `first_frame` and move as the ψ colour maps say.

        Args:
            prompt: one prompt or a list (the batch size).
            first_frame: PIL image, `(H, W, 3)` / `(B, H, W, 3)` array or `(3, H, W)` / `(B, 3, H, W)` tensor.
            psi_images: ψ colour maps (`psi_to_condition_rgb` output; for an OMCM with `condition="sketch"`, the
                streamline sketches, strokes 1): `(B, 3, F, H, W)` / `(B, 3, H, W)` tensors,
                `(H, W, 3)` / `(F, H, W, 3)` / `(B, F, H, W, 3)` arrays, a PIL image or a list of PIL frames;
                F = 1 is broadcast over all frames. Resized to (height, width).
            height, width: output size; default the first frame's size. Multiples of the VAE's scale factor.
            motion_scale: OMCM feature multiplier (0 disables motion control).
            motion_control_timestep_threshold: features apply for t >= this (default: the U-Net's config).
            noise_correlation: frame correlation of the initial noise (PYoCo's mixed prior; default: the U-Net's
                `sampling_noise_correlation` if recorded, else its `noise_correlation`, the one it was trained
                with; 0 = i.i.d. noise). Ignored when `latents` is given.
            psi: the physical stream function(s) `(B, H, W)` / `(H, W)` (tensor or array; any size with the video's
                aspect ratio) for a U-Net with `first_frame_guide="advected"`: its first-frame channels then hold
                the first frame carried along ψ's flow (`smoke_video.psi_advection`). Required by such a U-Net,
                ignored by a "static" one.
            guide_scale: multiplier of ψ in the guide (default `motion_scale`, so motion_scale=0 turns all of ψ's
                control off; 0 with motion_scale=1 leaves the OMCM alone, an ablation): the guide is then the
                first frame repeated.
            strength: how far the guide (the first frame repeated for a "static" U-Net) is noised to start from
                (SDEdit, Meng et al. 2022; `strength` in diffusers' video-to-video pipelines): the last
                round(strength x num_inference_steps) steps run, from the guide's latents noised to the first of
                them. 1 = from pure noise; 0 = no step at all: the guide through the VAE. Default: the U-Net's
                `sampling_strength`, else 1.
            noise_warp: move the shared part of the initial noise along ψ's flow from frame to frame
                (`warped_video_noise`, the idea of Go-with-the-Flow) instead of keeping it in place (PYoCo's mixed
                prior). Needs `psi`. Default: the U-Net's `noise_warp` (what it was trained with).
            first_frame_replacement: after every step, set frame 0 of the latents to the first frame's latent noised
                to the next timestep (clean after the last), as inpainting samplers do for known pixels: frame 0
                is then the first frame through the VAE, and the other frames are denoised beside it.
            prompt_embeds, negative_prompt_embeds: `(B, L, D)` text embeddings instead of `prompt` / `negative_prompt`
                (pass `prompt=None`), as in `AnimateDiffPipeline`.
            The other arguments follow `AnimateDiffPipeline`.
        """
        # 0. The first frame as a tensor (read once); the default size is its size.
        first_frame = rgb_to_tensor(first_frame, "first_frame", sequence_axis="batch")
        height = first_frame.shape[-2] if height is None else height
        width = first_frame.shape[-1] if width is None else width

        # 1. Check inputs.
        self.check_inputs(
            prompt,
            negative_prompt,
            num_frames,
            height,
            width,
            num_inference_steps,
            output_type,
            latents,
            callback_on_step_end_tensor_inputs,
            prompt_embeds,
            negative_prompt_embeds,
        )
        if prompt_embeds is not None:
            batch_size = prompt_embeds.shape[0]
        else:
            batch_size = 1 if isinstance(prompt, str) else len(prompt)
        self.check_scales(
            guidance_scale,
            motion_scale,
            motion_control_timestep_threshold,
            num_inference_steps,
            eta,
            decode_chunk_size,
        )
        if noise_correlation is not None and (
            isinstance(noise_correlation, bool)
            or not isinstance(noise_correlation, (int, float))
            or not 0.0 <= noise_correlation < 1.0
        ):
            raise ValueError(f"noise_correlation: expected a number in [0, 1) or None, got {noise_correlation!r}")
        if guide_scale is not None and (
            isinstance(guide_scale, bool)
            or not isinstance(guide_scale, (int, float))
            or not -MAX_MOTION_SCALE <= guide_scale <= MAX_MOTION_SCALE
        ):
            raise ValueError(
                f"guide_scale: expected a number in [-{MAX_MOTION_SCALE}, {MAX_MOTION_SCALE}] or None, got {guide_scale!r}"
            )
        strength = getattr(self.unet.config, "sampling_strength", None) if strength is None else strength
        strength = 1.0 if strength is None else strength
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not 0.0 <= strength <= 1.0:
            raise ValueError(f"strength: expected a number in [0, 1] or None, got {strength!r}")
        noise_warp = bool(getattr(self.unet.config, "noise_warp", False)) if noise_warp is None else noise_warp
        if not isinstance(noise_warp, bool):
            raise ValueError(f"noise_warp: expected True, False or None, got {noise_warp!r}")
        if (first_frame_replacement or strength < 1.0) and not hasattr(self.scheduler, "add_noise"):
            raise ValueError(
                f"first_frame_replacement / strength: expected a scheduler with add_noise, got "
                f"{type(self.scheduler).__name__}; pass first_frame_replacement=False and strength=1"
            )
        self._guidance_scale = guidance_scale
        device = self._execution_device
        copies = 2 if self.do_classifier_free_guidance else 1
        self.check_memory(batch_size, num_frames, height, width, decode_chunk_size, copies)

        # 2. Encode the prompt (negative first, as in diffusers), one copy per frame.
        prompt_embeds, negative_prompt_embeds = self.encode_prompt(
            prompt,
            device,
            self.do_classifier_free_guidance,
            negative_prompt,
            prompt_embeds=prompt_embeds,
            negative_prompt_embeds=negative_prompt_embeds,
        )
        if self.do_classifier_free_guidance:
            prompt_embeds = torch.cat([negative_prompt_embeds, prompt_embeds])  # (2B, L, D)
        prompt_embeds = prompt_embeds.repeat_interleave(num_frames, dim=0)  # (copies * B * F, L, D)

        # 3. The first frame and the guide (the same condition in both guidance branches, as in PIA): the first
        # frame's latent, and for an advected or physics guide the guide's frames encoded (frame 0 = the first
        # frame's latent). The guide's latents are also where sampling starts when strength < 1.
        guide_type = getattr(self.unet.config, "first_frame_guide", "static")
        scale = float(motion_scale if guide_scale is None else guide_scale)
        image = self.prepare_first_frame(first_frame, batch_size, height, width)  # (B, 3, H, W) in [0, 1]
        known_first = self.encode_first_frame(image, device, prompt_embeds.dtype)  # (B, C, h, w)
        needs_psi = (guide_type != "static" and scale != 0.0) or noise_warp
        psi_field = self.prepare_psi_field(psi, batch_size, height, width) if needs_psi else None
        guide_latents = None
        if guide_type != "static" or strength < 1.0:
            frames = self.guide_frames(image, psi_field, num_frames, scale)  # (B, F, 3, H, W)
            guide_latents = encode_video_frames(self.vae, frames.to(device), chunk=max(1, batch_size * num_frames))
            guide_latents = guide_latents.to(prompt_embeds.dtype)  # (B, C, F, h, w)
        first_frame_latents = known_first if guide_type == "static" else guide_latents
        first_frame_latents = torch.cat([first_frame_latents] * copies)

        # 4. ψ colour maps -> OMCM features, once per video (they do not depend on t).
        psi_maps = self.prepare_psi_images(psi_images, batch_size, num_frames, height, width, device)
        # A (B, 3, H, W) image for all frames is encoded once and its features repeated (see the adapter).
        features = self.motion_control_adapter(psi_maps, num_frames=num_frames)  # each (B * F, C_i, h_i, w_i)
        features = [torch.cat([f] * copies).to(prompt_embeds.dtype) for f in features]

        # 5. Timesteps: the last round(strength x steps) of the schedule (SDEdit; all of them at strength 1).
        self.scheduler.set_timesteps(num_inference_steps, device=device)
        timesteps = self.scheduler.timesteps
        if strength < 1.0:
            kept = min(int(round(num_inference_steps * strength)), num_inference_steps)
            timesteps = timesteps[(num_inference_steps - kept) * self.scheduler.order :]
            if hasattr(self.scheduler, "set_begin_index"):
                self.scheduler.set_begin_index((num_inference_steps - kept) * self.scheduler.order)
        self._num_timesteps = len(timesteps)

        # 6. Initial noise (warped along ψ when asked), added to the guide when strength < 1; frame 0 replaced by
        # the noised first frame when asked.
        if noise_correlation is None:
            noise_correlation = default_noise_correlation(self.unet.config)
        flow = latent_flow(psi_field, self.pixels_per_frame() * scale, self.vae_scale_factor) if noise_warp else None
        latents = self.prepare_latents(
            batch_size,
            num_frames,
            height,
            width,
            prompt_embeds.dtype,
            device,
            generator,
            latents,
            noise_correlation,
            flow,
        )
        noise = latents / self.scheduler.init_noise_sigma
        if strength < 1.0:
            latents = (
                self.scheduler.add_noise(guide_latents, noise, timesteps[:1]) if len(timesteps) else guide_latents
            )
        step_kwargs = extra_step_kwargs(self.scheduler, generator, eta)
        known = known_first if first_frame_replacement else None
        if known is not None:
            known_noise = noise[:, :, 0]
            frame0 = self.scheduler.add_noise(known, known_noise, timesteps[:1]) if len(timesteps) else known
            latents = latents.clone()
            latents[:, :, 0] = frame0 if strength < 1.0 else frame0 * self.scheduler.init_noise_sigma

        # 7. Denoising loop.
        num_warmup_steps = max(len(timesteps) - num_inference_steps * self.scheduler.order, 0)
        with self.progress_bar(total=len(timesteps) // self.scheduler.order) as progress_bar:
            for i, t in enumerate(timesteps):
                latent_model_input = torch.cat([latents] * copies)
                latent_model_input = self.scheduler.scale_model_input(latent_model_input, t)
                noise_pred = self.unet(
                    latent_model_input,
                    t,
                    encoder_hidden_states=prompt_embeds,
                    first_frame_latents=first_frame_latents,
                    motion_control_features=features,
                    motion_scale=motion_scale,
                    motion_control_timestep_threshold=motion_control_timestep_threshold,
                ).sample
                if self.do_classifier_free_guidance:
                    noise_uncond, noise_text = noise_pred.chunk(2)
                    noise_pred = noise_uncond + guidance_scale * (noise_text - noise_uncond)
                latents = self.scheduler.step(noise_pred, t, latents, **step_kwargs).prev_sample
                if known is not None:
                    latents[:, :, 0] = (
                        known
                        if i == len(timesteps) - 1
                        else self.scheduler.add_noise(known, known_noise, timesteps[i + 1 : i + 2])
                    )

                if callback_on_step_end is not None:
                    available = {"latents": latents, "prompt_embeds": prompt_embeds}
                    callback_kwargs = {k: available[k] for k in callback_on_step_end_tensor_inputs}
                    callback_outputs = callback_on_step_end(self, i, t, callback_kwargs)
                    latents = callback_outputs.pop("latents", latents)
                    prompt_embeds = callback_outputs.pop("prompt_embeds", prompt_embeds)

                if i == len(timesteps) - 1 or ((i + 1) > num_warmup_steps and (i + 1) % self.scheduler.order == 0):
                    progress_bar.update()

        # 8. Decode (never garbage: a NaN/Inf anywhere is an error, not an output).
        if not bool(torch.isfinite(latents).all()):
            raise ValueError(
                f"latents: expected finite values after denoising, got NaN or Inf (guidance_scale={guidance_scale}, "
                f"motion_scale={motion_scale}: too large for these weights, or the weights are broken)"
            )
        if output_type == "latent":
            video = latents
        else:
            decoded = self.decode_latents(latents, decode_chunk_size)  # (B, 3, F, H, W)
            if not bool(torch.isfinite(decoded).all()):
                raise ValueError("frames: expected finite values from the VAE decoder, got NaN or Inf")
            video = self.video_processor.postprocess_video(decoded, output_type)

        # 9. Offload all models.
        self.maybe_free_model_hooks()
        if not return_dict:
            return (video,)
        return AnimateDiffPipelineOutput(frames=video)
