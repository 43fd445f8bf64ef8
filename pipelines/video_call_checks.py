"""The video stage's argument checks, each under the argument's own name, before any work (diffusers' `check_inputs`).

`MotionControlVideoPipeline` inherits them; they read only its components' configs (`unet`, `vae`,
`text_encoder`, `scheduler`, `motion_control_adapter`).
"""

from __future__ import annotations

import math

import torch

from smoke_video import budget
from smoke_video.models.unet_motion_control import DEFAULT_NUM_INFERENCE_STEPS, check_residual_scale
from smoke_video.pipelines.call_checks import (
    MACS_PER_SECOND,
    MAX_CALL_SECONDS,
    check_bool,
    check_generator,
    check_int,
    check_one_of,
    unet_macs,
)


MAX_GUIDANCE_SCALE = 100.0  # classifier-free guidance; typical values are 1-15
MAX_MOTION_SCALE = 100.0  # OMCM feature multiplier; 1 is the trained scale


class VideoCallChecks:
    """`check_inputs` (the call's tensors and sizes), `check_scales` (its numbers) and the memory bound."""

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
        check_one_of("prompt / prompt_embeds", prompt, prompt_embeds)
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
        check_one_of(
            "negative_prompt / negative_prompt_embeds", negative_prompt, negative_prompt_embeds, required=False
        )
        if negative_prompt_embeds is not None and not isinstance(negative_prompt_embeds, torch.Tensor):
            raise ValueError(
                f"negative_prompt_embeds: expected a torch.Tensor or None, got {type(negative_prompt_embeds).__name__}"
            )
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
        check_int("num_frames", num_frames, 1, self.unet.config.motion_max_seq_length)
        check_int(
            "num_inference_steps", num_inference_steps, 1, self.scheduler.config.get("num_train_timesteps", 1000)
        )
        for name, value in (("height", height), ("width", width)):
            check_int(name, value, 1, 1 << 20)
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
            if not isinstance(latents, torch.Tensor) or not latents.is_floating_point():
                raise ValueError(
                    f"latents: expected a floating-point torch.Tensor or None, got {type(latents).__name__}"
                )
            expected = (batch_size, self.unet.config.out_channels, num_frames, height // s, width // s)
            if tuple(latents.shape) != expected:
                raise ValueError(f"latents: expected shape {expected}, got {tuple(latents.shape)}")
            if not bool(torch.isfinite(latents).all()):
                raise ValueError("latents: expected finite values, got NaN or inf")
        inputs = callback_on_step_end_tensor_inputs
        if not (isinstance(inputs, (list, tuple)) and all(isinstance(k, str) for k in inputs)):
            raise ValueError(f"callback_on_step_end_tensor_inputs: expected a list of names, got {inputs!r:.80}")
        unknown = [k for k in inputs if k not in self._callback_tensor_inputs]
        if unknown:
            raise ValueError(
                f"callback_on_step_end_tensor_inputs: expected a subset of {self._callback_tensor_inputs}, got {unknown}"
            )

    def check_call_types(
        self,
        callback_on_step_end: object,
        generator: object,
        return_dict: object,
        first_frame_replacement: object,
        batch_size: int,
    ) -> None:
        """The call's remaining arguments: a callable callback, torch generators (one per prompt in a list), and
        booleans."""
        if callback_on_step_end is not None and not callable(callback_on_step_end):
            raise ValueError(
                f"callback_on_step_end: expected a callable or None, got {type(callback_on_step_end).__name__}"
            )
        check_generator(generator, batch_size)
        check_bool("return_dict", return_dict)
        check_bool("first_frame_replacement", first_frame_replacement)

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
        self,
        batch_size: int,
        num_frames: int,
        height: int,
        width: int,
        decode_chunk_size: int = 16,
        copies: int = 2,
        num_inference_steps: int = 1,
        max_seconds: float = MAX_CALL_SECONDS,
    ) -> None:
        """Refuse a size whose activations cannot fit in the execution device's free memory, or whose U-Net steps
        on a CPU would take longer than `max_seconds` (with the estimate)."""
        needed, what = self.activation_bytes(batch_size, num_frames, height, width, decode_chunk_size, copies)
        device = self._execution_device
        available = torch.cuda.mem_get_info(device)[0] if device.type == "cuda" else budget.available_memory()
        try:
            budget.check_memory("height/width", needed, what, available)
        except budget.BudgetError as err:
            raise ValueError(f"{err}; use a smaller size, fewer frames or a smaller decode_chunk_size") from None
        if device.type != "cpu":
            return
        s = self.vae_scale_factor
        macs = unet_macs(self.unet.config, height / s, width / s) * copies * batch_size * num_frames
        seconds = macs * num_inference_steps / MACS_PER_SECOND
        if seconds > max_seconds:
            raise ValueError(
                f"height/width: expected a call that finishes within {budget.format_seconds(max_seconds)}, got "
                f"{height}x{width} x {num_frames} frames: about {budget.format_seconds(seconds)} of the U-Net's "
                f"{num_inference_steps} steps on one CPU core; use a smaller size, fewer frames or fewer steps"
            )

    def sampling_options(
        self, strength: float | None, noise_warp: bool | None, guide_residual: bool | None = None
    ) -> tuple[float, bool, bool]:
        """`strength`, `noise_warp` and `guide_residual` with None replaced by the U-Net's recorded defaults
        (`sampling_strength`, else 1; `noise_warp`, else False; `guide_residual`, else False)."""
        if strength is None:
            strength = getattr(self.unet.config, "sampling_strength", None)
            strength = 1.0 if strength is None else strength
        if noise_warp is None:
            noise_warp = bool(getattr(self.unet.config, "noise_warp", False))
        if guide_residual is None:
            guide_residual = bool(getattr(self.unet.config, "guide_residual", False))
        return strength, noise_warp, guide_residual

    def num_inference_steps_option(self, num_inference_steps: int | None) -> int:
        """`num_inference_steps`, None replaced by the U-Net's `sampling_num_inference_steps` (else 25); a given
        value is returned as it is, for `check_inputs` to check."""
        if num_inference_steps is not None:
            return num_inference_steps
        recorded = getattr(self.unet.config, "sampling_num_inference_steps", None)
        return DEFAULT_NUM_INFERENCE_STEPS if recorded is None else int(recorded)

    def residual_scale_option(self, residual_scale: float | None) -> float:
        """`residual_scale` checked, None replaced by the U-Net's `sampling_residual_scale` (else 1); only a
        `residual_to_guide` U-Net samples a residual to scale."""
        if residual_scale is None:
            recorded = getattr(self.unet.config, "sampling_residual_scale", None)
            return 1.0 if recorded is None else float(recorded)
        check_residual_scale(residual_scale)
        if not getattr(self.unet.config, "residual_to_guide", False) and residual_scale != 1.0:
            raise ValueError(
                f"residual_scale: expected None or 1 for a U-Net with residual_to_guide=False (it samples the "
                f"video's latents, not a residual to the guide), got {residual_scale!r}"
            )
        return float(residual_scale)

    def check_sampling(
        self,
        noise_correlation: float | None,
        guide_scale: float | None,
        strength: float,
        noise_warp: bool,
        first_frame_replacement: bool,
        guide_residual: bool = False,
    ) -> None:
        """The starting point's settings: the noise prior, the guide's scale, SDEdit's strength, the warped noise."""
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
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not 0.0 <= strength <= 1.0:
            raise ValueError(f"strength: expected a number in [0, 1] or None, got {strength!r}")
        if not isinstance(noise_warp, bool):
            raise ValueError(f"noise_warp: expected True, False or None, got {noise_warp!r}")
        if not isinstance(guide_residual, bool):
            raise ValueError(f"guide_residual: expected True, False or None, got {guide_residual!r}")
        if (first_frame_replacement or strength < 1.0) and not hasattr(self.scheduler, "add_noise"):
            raise ValueError(
                f"first_frame_replacement / strength: expected a scheduler with add_noise, got "
                f"{type(self.scheduler).__name__}; pass first_frame_replacement=False and strength=1"
            )
