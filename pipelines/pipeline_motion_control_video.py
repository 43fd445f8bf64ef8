"""Prompt + first frame + ψ colour maps -> smoke video: AnimateDiff with MotionCtrl's OMCM (dissertation §7.1.3).

Modelled on diffusers' `AnimateDiffPipeline`. `SmokeVideoPipeline` composes this pipeline; its public names
(`MotionControlVideoPipeline`, `__call__` arguments, `from_sd15`) are stable.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import torch
from diffusers import AutoencoderKL, DiffusionPipeline, MotionAdapter, UNet2DConditionModel
from diffusers.pipelines.animatediff.pipeline_output import AnimateDiffPipelineOutput
from diffusers.schedulers import DDIMScheduler, KarrasDiffusionSchedulers
from diffusers.video_processor import VideoProcessor
from transformers import CLIPTextModel, CLIPTokenizer

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import (
    MOTION_CONTROL_TIMESTEP_THRESHOLD,
    UNetMotionControlModel,
    default_noise_correlation,
)
from smoke_video.pipelines.call_state import CallStateMixin
from smoke_video.pipelines.latents import (
    encode_video_frames,
    extra_step_kwargs,
    initial_noise,
    latent_flow,
    mixed_video_noise,
    unscale_latents,
    warped_video_noise,
)
from smoke_video.pipelines.pipeline_folder import CustomPipelineFolderMixin
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import check_guidance_scale
from smoke_video.pipelines.presets import ANIMATEDIFF_DDIM_SETTINGS
from smoke_video.pipelines.video_call_checks import VideoCallChecks
from smoke_video.pipelines.video_guide_inputs import VideoGuideInputs
from smoke_video.pipelines.video_input import rgb_to_tensor
from smoke_video.provenance import Provenance
from smoke_video.text import warn_if_truncated


DEFAULT_VIDEO_GUIDANCE_SCALE = 7.5  # diffusers' text guidance, for a pipeline whose config records no other


class MotionControlVideoPipeline(
    VideoGuideInputs, VideoCallChecks, CallStateMixin, CustomPipelineFolderMixin, DiffusionPipeline
):
    r"""Text + first frame + ψ image(s) -> video, with `UNetMotionControlModel` and the OMCM `MotionControlAdapter`.

    Components: `vae` (`AutoencoderKL`, smoke frames), `text_encoder` (`CLIPTextModel`), `tokenizer`
    (`CLIPTokenizer`), `unet` (`UNetMotionControlModel`), `motion_control_adapter` (`MotionControlAdapter`; its
    `downscale_factor` must equal the VAE's scale factor), `scheduler` (any diffusers scheduler; DDIM by default
    in `from_sd15`). Returns `AnimateDiffPipelineOutput(frames=...)`: "np" `(B, F, H, W, 3)`, "pt"
    `(B, F, 3, H, W)` in [0, 1], "pil" lists of frames, "latent" `(B, C, F, h, w)`. `sampling_guidance_scale`
    (config, saved in `model_index.json`; default 7.5): the classifier-free guidance a call uses when it names
    none, recorded by the training scripts (`--sampling_guidance_scale`) as the sketch stages record theirs.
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
        sampling_guidance_scale: float = DEFAULT_VIDEO_GUIDANCE_SCALE,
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
        check_guidance_scale(sampling_guidance_scale, "sampling_guidance_scale")
        self.register_to_config(sampling_guidance_scale=float(sampling_guidance_scale))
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
        num_inference_steps: int | None = None,
        guidance_scale: float | None = None,
        negative_prompt: str | list[str] | None = None,
        motion_scale: float = 1.0,
        motion_control_timestep_threshold: int | None = None,
        noise_correlation: float | None = None,
        first_frame_replacement: bool = True,
        psi: Any = None,
        guide_scale: float | None = None,
        strength: float | None = None,
        noise_warp: bool | None = None,
        guide_residual: bool | None = None,
        residual_scale: float | None = None,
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
            num_inference_steps: denoising steps of the whole schedule (strength < 1 runs the last part of it);
                None: the U-Net's `sampling_num_inference_steps`, else 25.
            guidance_scale: classifier-free guidance (1 = none); None: the pipeline's `sampling_guidance_scale`.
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
                them (a `residual_to_guide` U-Net: from the zero residual noised, the same start; its samples get
                the guide's latents added back). 1 = from pure noise; 0 = no step at all: the guide through the
                VAE. Default: the U-Net's `sampling_strength`, else 1.
            noise_warp: move the shared part of the initial noise along ψ's flow from frame to frame
                (`warped_video_noise`, the idea of Go-with-the-Flow) instead of keeping it in place (PYoCo's mixed
                prior). Needs `psi`. Default: the U-Net's `noise_warp` (what it was trained with).
            guide_residual: decode only what sampling changed: the frames are the guide's own frames plus
                decode(latents) - decode(guide's latents), so what the sampler leaves alone keeps the guide's pixels
                instead of the VAE's round trip of them (at strength 0 the output is the guide itself). Needs a
                guide (an "advected" or "physics" U-Net, or strength < 1). Default: the U-Net's `guide_residual`,
                else False.
            residual_scale: for a `residual_to_guide` U-Net, the sampled residual is multiplied by this before the
                guide's latents are added back: 1 = as sampled, 0 = the guide, in between the learned correction
                shrunk toward the guide (what a one-step mean over-corrects, it corrects less). Default: the
                U-Net's `sampling_residual_scale`, else 1. Other U-Nets: None or 1.
            first_frame_replacement: after every step, set frame 0 of the latents to the first frame's latent noised
                to the next timestep (clean after the last), as inpainting samplers do for known pixels: frame 0
                is then the first frame through the VAE, and the other frames are denoised beside it.
            prompt_embeds, negative_prompt_embeds: `(B, L, D)` text embeddings instead of `prompt` / `negative_prompt`
                (pass `prompt=None`), as in `AnimateDiffPipeline`.
            The other arguments follow `AnimateDiffPipeline`.
        """
        # 0. The first frame as a tensor (read once); the default size is its size; the recorded guidance.
        guidance_scale = self.config.sampling_guidance_scale if guidance_scale is None else guidance_scale
        num_inference_steps = self.num_inference_steps_option(num_inference_steps)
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
        self.check_call_types(callback_on_step_end, generator, return_dict, first_frame_replacement, batch_size)
        self.check_scales(
            guidance_scale,
            motion_scale,
            motion_control_timestep_threshold,
            num_inference_steps,
            eta,
            decode_chunk_size,
        )
        strength, noise_warp, guide_residual = self.sampling_options(strength, noise_warp, guide_residual)
        residual_scale = self.residual_scale_option(residual_scale)
        self.check_sampling(
            noise_correlation, guide_scale, strength, noise_warp, first_frame_replacement, guide_residual
        )
        sampled = num_inference_steps if strength >= 1.0 else round(num_inference_steps * strength)  # steps run
        self._guidance_scale = guidance_scale
        device = self._execution_device
        copies = 2 if self.do_classifier_free_guidance else 1
        self.check_memory(batch_size, num_frames, height, width, decode_chunk_size, copies, sampled)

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
        needs_psi = (guide_type != "static" and scale != 0.0) or noise_warp
        psi_field = self.prepare_psi_field(psi, batch_size, height, width) if needs_psi else None
        residual = bool(getattr(self.unet.config, "residual_to_guide", False))  # the U-Net denoises z - z_guide
        guide_latents = frames = None
        if guide_type != "static" or strength < 1.0 or guide_residual or residual:
            frames = self.guide_frames(image, psi_field, num_frames, scale)  # (B, F, 3, H, W)
            if guide_residual and sampled == 0 and output_type != "latent":  # no step: the guide is the video
                video = self.video_processor.postprocess_video(frames.permute(0, 2, 1, 3, 4).float(), output_type)
                self.maybe_free_model_hooks()
                return AnimateDiffPipelineOutput(frames=video) if return_dict else (video,)
            guide_latents = encode_video_frames(self.vae, frames.to(device), chunk=max(1, batch_size * num_frames))
            guide_latents = guide_latents.to(prompt_embeds.dtype)  # (B, C, F, h, w)
            known_first = guide_latents[:, :, 0]  # the guide's frame 0 is the first frame: encoded once
        else:
            known_first = self.encode_first_frame(image, device, prompt_embeds.dtype)  # (B, C, h, w)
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
            timesteps = timesteps[(num_inference_steps - sampled) * self.scheduler.order :]
            if hasattr(self.scheduler, "set_begin_index"):
                self.scheduler.set_begin_index((num_inference_steps - sampled) * self.scheduler.order)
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
        start = torch.zeros_like(guide_latents) if residual else guide_latents  # "the guide, unchanged"
        if strength < 1.0:
            latents = self.scheduler.add_noise(start, noise, timesteps[:1]) if len(timesteps) else start
        step_kwargs = extra_step_kwargs(self.scheduler, generator, eta)
        known = (torch.zeros_like(known_first) if residual else known_first) if first_frame_replacement else None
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
        if residual:
            latents = guide_latents + residual_scale * latents  # the residual sampled -> the video's latents
        if output_type == "latent":
            video = latents
        else:
            if guide_residual:
                change = self.decode_latents(latents, decode_chunk_size) - self.decode_latents(
                    guide_latents, decode_chunk_size
                )
                decoded = (frames.permute(0, 2, 1, 3, 4).to(device) + change).clamp(-1.0, 1.0)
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
