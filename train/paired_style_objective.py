"""The paired style objective: img2img from a noised *unstyled* frame must land on the styled one.

The dissertation's style LoRA (Sec. 6.2) learns the styled images alone: the DDPM loss on noised styled latents.
At generation, img2img (SDEdit) starts from the noised unstyled first frame, which the LoRA never saw; a style that
changes the background (ink on white paper) then needs so much noise that the smoke's shape is gone (measured on
the val split: smoke-mask IoU 0.01 at strength 0.6, BENCHMARKS.md "Style step"). A procedural style gives every
training image its unstyled source, so the LoRA can learn the step it is used for. With x_t built from
clean = styled + lambda (source - styled) (lambda = u sqrt(SNR(t_max) / SNR(t)), u ~ U(0, 1): how much of the
source DDIM's trajectory from t_max still carries at t when every x0 it predicts is the styled frame; u = 0 is the
plain objective), the target is the one whose x0 is the styled latent: the effective noise
eps' = (x_t - sqrt(abar_t) styled) / sqrt(1 - abar_t), through the scheduler's prediction type.
"""

from __future__ import annotations

import torch
from diffusers.schedulers.scheduling_utils import SchedulerMixin


def paired_noisy_latents(
    styled: torch.Tensor,
    source: torch.Tensor,
    noise: torch.Tensor,
    timesteps: torch.Tensor,
    scheduler: SchedulerMixin,
    max_timestep: int,
    mix: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_t, eps') for styled and source latents (B, C, h, w), t <= max_timestep, `mix` u in [0, 1] (B,)."""
    if not 0 < max_timestep < scheduler.config.num_train_timesteps:
        raise ValueError(f"paired objective: expected 0 < max_timestep < T, got {max_timestep}")
    abar = scheduler.alphas_cumprod.to(styled.device, torch.float32)
    a = abar[timesteps].view(-1, 1, 1, 1)
    snr, snr_max = a / (1.0 - a), abar[max_timestep] / (1.0 - abar[max_timestep])
    lam = mix.view(-1, 1, 1, 1).to(styled.dtype) * torch.sqrt(snr_max / snr).clamp(max=1.0)
    clean = styled + lam * (source - styled)
    noisy = a.sqrt() * clean + (1.0 - a).sqrt() * noise
    effective_noise = (noisy - a.sqrt() * styled) / (1.0 - a).sqrt()
    return noisy, effective_noise
