"""How the condition-concatenated latent diffusion models join their two latents (Dissertation Sec. 6.1.2, Fig. 7.6).

The sketch -> ψ and masked sketch -> first frame U-Nets see the noisy target latent z_t with the condition latent
c = E_s(sketch) concatenated along channels (Rombach et al. 2022). Shared by the pipelines (inference) and
`smoke_video.train.objectives` (the training loss, which lives in `train/`).
"""

from __future__ import annotations

import torch


def concat_condition(noisy_latents: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
    """Concatenate the condition latent to the noisy latent along channels: (B, C, h, w) + (B, Cc, h, w)."""
    if noisy_latents.shape[0] != cond_latents.shape[0] or noisy_latents.shape[2:] != cond_latents.shape[2:]:
        raise ValueError(
            "concat_condition: expected latents and condition latents with the same batch and spatial size, "
            f"got {tuple(noisy_latents.shape)} and {tuple(cond_latents.shape)}"
        )
    return torch.cat([noisy_latents, cond_latents.to(noisy_latents.dtype)], dim=1)  # (B, C + Cc, h, w)
