"""The DDPM training objective of the condition-concatenated latent diffusion models.

Sketch -> ψ and masked sketch -> first frame (Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6): the
target latent z0 = E(x) is noised to z_t (Ho et al. 2020), the condition latent c = E_s(sketch)
is concatenated along channels, and a `UNet2DModel` predicts the scheduler's target
(ε, v or x0) with an MSE loss. Pure: tensors and models in, a scalar loss out.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers import UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils.torch_utils import randn_tensor

from smoke_video.pipelines.latents import concat_condition


def conditional_ldm_loss(
    unet: UNet2DModel,
    noise_scheduler: SchedulerMixin,
    latents: torch.Tensor,
    cond_latents: torch.Tensor,
    generator: torch.Generator | None = None,
    timesteps: torch.Tensor | None = None,
) -> torch.Tensor:
    """DDPM loss (Ho et al. 2020, eq. 14) of a condition-concatenated U-Net on scaled latents (B, C, h, w)."""
    expected = latents.shape[1] + cond_latents.shape[1]
    if unet.config.in_channels != expected:
        raise ValueError(
            f"conditional_ldm_loss: expected a U-Net with in_channels = latent + condition channels = {expected}, "
            f"got {unet.config.in_channels}"
        )
    batch = latents.shape[0]
    noise = randn_tensor(latents.shape, generator=generator, device=latents.device, dtype=latents.dtype)
    if timesteps is None:
        num_train = noise_scheduler.config.num_train_timesteps
        gen_device = generator.device if generator is not None else torch.device("cpu")
        timesteps = torch.randint(0, num_train, (batch,), generator=generator, device=gen_device)
    timesteps = timesteps.to(latents.device).long()
    noisy = noise_scheduler.add_noise(latents, noise, timesteps)
    prediction = unet(concat_condition(noisy, cond_latents), timesteps).sample
    prediction_type = noise_scheduler.config.prediction_type
    if prediction_type == "epsilon":
        target = noise
    elif prediction_type == "v_prediction":
        target = noise_scheduler.get_velocity(latents, noise, timesteps)
    elif prediction_type == "sample":
        target = latents
    else:
        raise ValueError(
            f"conditional_ldm_loss: expected prediction_type 'epsilon', 'v_prediction' or 'sample', got {prediction_type!r}"
        )
    return F.mse_loss(prediction.float(), target.float())
