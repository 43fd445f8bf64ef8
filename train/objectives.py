"""Training objectives: diffusion targets, the conditional LDM loss, the video loss and MotionCtrl's timestep sampler.

- `prediction_target`: what the denoiser regresses to under the scheduler's `prediction_type` — ε (Ho et al.
  2020), v = √ᾱ ε − √(1−ᾱ) x0 (Salimans & Ho 2022) or x0.
- `conditional_ldm_loss`: the condition-concatenated LDMs, sketch -> ψ and masked sketch -> first frame
  (Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6).
- `video_loss`: the same objective on video latents (B, C, F, h, w) for `UNetMotionControlModel`.
- `sample_motion_control_timesteps`: MotionCtrl's OMCM recipe, t ∈ [threshold, T) with probability p_high.

Pure: tensors, models and generators in, tensors out.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from diffusers import UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils.torch_utils import randn_tensor

from smoke_video.models.unet_motion_control import MOTION_CONTROL_TIMESTEP_THRESHOLD
from smoke_video.pipelines.latents import concat_condition


PREDICTION_TYPES = ("epsilon", "v_prediction", "sample")


def prediction_target(
    noise_scheduler: SchedulerMixin, latents: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor
) -> torch.Tensor:
    """The regression target of `noise_scheduler.config.prediction_type`: ε, v (Salimans & Ho 2022) or x0."""
    prediction_type = noise_scheduler.config.prediction_type
    if prediction_type == "epsilon":
        return noise
    if prediction_type == "v_prediction":
        return noise_scheduler.get_velocity(latents, noise, timesteps)
    if prediction_type == "sample":
        return latents
    raise ValueError(f"prediction_type: expected one of {PREDICTION_TYPES}, got {prediction_type!r}")


def predicted_sample(
    noise_scheduler: SchedulerMixin, noisy: torch.Tensor, prediction: torch.Tensor, timesteps: torch.Tensor
) -> torch.Tensor:
    """The clean latents x̂0 that a prediction of `noise_scheduler.config.prediction_type` implies at x_t = `noisy`.

    x̂0 = (x_t − √(1−ᾱ) ε̂) / √ᾱ (ε), √ᾱ x_t − √(1−ᾱ) v̂ (v, Salimans & Ho 2022), or the prediction itself (x0);
    ᾱ is broadcast over every trailing dimension, so video latents (B, C, F, h, w) work as they are.
    """
    alphas = noise_scheduler.alphas_cumprod.to(device=noisy.device, dtype=torch.float32)[timesteps.long()]
    shape = (-1,) + (1,) * (noisy.ndim - 1)
    a, s = alphas.sqrt().reshape(shape), (1.0 - alphas).sqrt().reshape(shape)
    prediction_type = noise_scheduler.config.prediction_type
    if prediction_type == "epsilon":
        return (noisy.float() - s * prediction.float()) / a
    if prediction_type == "v_prediction":
        return a * noisy.float() - s * prediction.float()
    if prediction_type == "sample":
        return prediction.float()
    raise ValueError(f"prediction_type: expected one of {PREDICTION_TYPES}, got {prediction_type!r}")


def motion_loss(predicted: torch.Tensor, latents: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """MSE between the frame differences x̂0[f+1] − x̂0[f] and x0[f+1] − x0[f] of video latents (B, C, F, h, w).

    The plain loss is almost all appearance (frames of a smoke clip differ by a few % of their content); this term
    weighs what changes from frame to frame, the part motion control is about (cf. MotionDirector's
    appearance-debiased temporal loss, Zhao et al. 2023).
    """
    if latents.ndim != 5 or latents.shape[2] < 2:
        raise ValueError(f"motion_loss: expected latents (B, C, F >= 2, h, w), got {tuple(latents.shape)}")
    return denoising_loss(predicted.diff(dim=2), latents.float().diff(dim=2), reduction)


def smoke_pixel_weights(frames: torch.Tensor, smoke_weight: float, full_at: float | None = None) -> torch.Tensor:
    """Per-pixel loss weights (B, 1, H, W) = 1 + `smoke_weight` x the RGB distance d (in [0, 1] units) of each pixel
    of frames (B, 3, H, W) in [-1, 1] from its frame's background, the per-channel median of the border pixels; with
    `full_at`, 1 + `smoke_weight` x min(d / full_at, 1): thin smoke weighs as much as thick once it is visible.

    Smoke covers a few % of a frame, so plain MSE is mostly the background's: its colour is what an autoencoder
    trained on it loses first (the round trip of true frames kept the prompt's smoke colour 10 % of the time).
    """
    border = torch.cat([frames[:, :, 0], frames[:, :, -1], frames[:, :, :, 0], frames[:, :, :, -1]], dim=-1)
    background = border.median(dim=-1).values[:, :, None, None]  # (B, 3, 1, 1)
    distance = ((frames.float() - background) / 2.0).pow(2).sum(dim=1, keepdim=True).sqrt()  # (B, 1, H, W)
    if full_at is not None:
        distance = (distance / full_at).clamp(max=1.0)
    return 1.0 + smoke_weight * distance


def check_smoke_weight(smoke_weight: float, full_at: float | None) -> None:
    """`--smoke_weight` / `--smoke_weight_full_at` of the scripts that use `smoke_pixel_weights`."""
    if not smoke_weight >= 0.0:
        raise ValueError(f"--smoke_weight: expected >= 0, got {smoke_weight}")
    if full_at is not None and not (full_at > 0.0 and smoke_weight > 0.0):
        raise ValueError(
            f"--smoke_weight_full_at: expected a distance > 0 with --smoke_weight > 0, got {full_at} "
            f"with --smoke_weight {smoke_weight}"
        )


def latent_weights(pixel_weights: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Pixel loss weights (B, 1, H, W) -> the latent grid (B, 1, h, w): the mean over each latent's pixels."""
    return F.interpolate(pixel_weights.float(), size=tuple(size), mode="area")


def denoising_loss(
    prediction: torch.Tensor, target: torch.Tensor, reduction: str = "mean", weights: torch.Tensor | None = None
) -> torch.Tensor:
    """MSE in float32; `reduction="none"` gives one loss per sample (B,) (for per-clip comparisons such as G).

    `weights` (B, 1, h, w), positive: each sample's loss is its weighted mean over positions (all ones: the MSE).
    """
    if reduction not in ("mean", "none"):
        raise ValueError(f"denoising_loss: expected reduction 'mean' or 'none', got {reduction!r}")
    if prediction.shape != target.shape:
        raise ValueError(
            f"denoising_loss: expected prediction and target of one shape, got {tuple(prediction.shape)} "
            f"and {tuple(target.shape)}"
        )
    error = F.mse_loss(prediction.float(), target.float(), reduction="none")
    if weights is not None:
        expected = (prediction.shape[0], 1, *prediction.shape[2:])
        if tuple(weights.shape) != expected:
            raise ValueError(
                f"denoising_loss: expected weights (B, 1, *spatial) = {expected}, got {tuple(weights.shape)}"
            )
        per_sample = (error * weights.float()).flatten(1).mean(1) / weights.float().flatten(1).mean(1)
        return per_sample.mean() if reduction == "mean" else per_sample
    return error.mean() if reduction == "mean" else error.flatten(1).mean(1)  # () or (B,)


def sample_timesteps(
    batch_size: int,
    noise_scheduler: SchedulerMixin,
    generator: torch.Generator | None = None,
    high: int | None = None,
    low: int | None = None,
) -> torch.Tensor:
    """t ~ U{0, ..., T-1} (Ho et al. 2020), or U{low, ..., high-1}, int64 (batch_size,) on the generator's device."""
    device = generator.device if generator is not None else torch.device("cpu")
    num_train = noise_scheduler.config.num_train_timesteps
    high = num_train if high is None else min(int(high), num_train)
    low = 0 if low is None else int(low)
    if not 0 <= low < high:
        raise ValueError(f"timesteps: expected 0 <= low < high = {high}, got low = {low}")
    return torch.randint(low, high, (batch_size,), generator=generator, device=device)


def conditional_ldm_loss(
    unet: UNet2DModel,
    noise_scheduler: SchedulerMixin,
    latents: torch.Tensor,
    cond_latents: torch.Tensor,
    generator: torch.Generator | None = None,
    timesteps: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    reduction: str = "mean",
    class_labels: torch.Tensor | None = None,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """DDPM loss (Ho et al. 2020, eq. 14) of a condition-concatenated U-Net on scaled latents (B, C, h, w).

    `noise` and `timesteps` default to draws from `generator` (the global RNG without one). `class_labels` is the
    U-Net's class input (the first-frame stage: the projected pooled prompt embedding (B, time-embedding width)).
    `weights` (B, 1, h, w): per-position loss weights (`latent_weights`; `denoising_loss`).
    """
    expected = latents.shape[1] + cond_latents.shape[1]
    in_channels = getattr(unet, "module", unet).config.in_channels  # DDP wraps the model in `.module`
    if in_channels != expected:
        raise ValueError(
            f"conditional_ldm_loss: expected a U-Net with in_channels = latent + condition channels = {expected}, "
            f"got {in_channels}"
        )
    if noise is None:
        noise = randn_tensor(latents.shape, generator=generator, device=latents.device, dtype=latents.dtype)
    if timesteps is None:
        timesteps = sample_timesteps(latents.shape[0], noise_scheduler, generator)
    timesteps = timesteps.to(latents.device).long()
    noisy = noise_scheduler.add_noise(latents, noise, timesteps)
    prediction = unet(concat_condition(noisy, cond_latents), timesteps, class_labels=class_labels).sample
    target = prediction_target(noise_scheduler, latents, noise, timesteps)
    return denoising_loss(prediction, target, reduction, weights)


def video_loss(
    unet: torch.nn.Module,
    noise_scheduler: SchedulerMixin,
    latents: torch.Tensor,
    encoder_hidden_states: torch.Tensor,
    timesteps: torch.Tensor,
    noise: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    reduction: str = "mean",
    motion_loss_weight: float = 0.0,
    **unet_kwargs,
) -> torch.Tensor:
    """Denoising loss of a video U-Net on scaled latents (B, C, F, h, w), one timestep per clip.

    `unet_kwargs` go to the U-Net's forward (`first_frame_latents`, `motion_control_features`, `motion_scale`,
    ...). Fixed `noise` and `timesteps` make the loss comparable across conditions (e.g. own vs another clip's ψ).
    `motion_loss_weight` > 0 adds that multiple of `motion_loss` on the x̂0 the prediction implies.
    """
    if latents.ndim != 5:
        raise ValueError(f"video_loss: expected latents (B, C, F, h, w), got {tuple(latents.shape)}")
    batch, _, num_frames = latents.shape[:3]
    timesteps = timesteps.to(latents.device).long().reshape(-1)
    if timesteps.shape[0] != batch:
        raise ValueError(f"video_loss: expected {batch} timesteps (one per clip), got {timesteps.shape[0]}")
    if noise is None:
        noise = randn_tensor(latents.shape, generator=generator, device=latents.device, dtype=latents.dtype)
    # Schedulers index their ᾱ table by timestep and broadcast over trailing dims, so 5-D latents work as they are.
    noisy = noise_scheduler.add_noise(latents, noise, timesteps)  # (B, C, F, h, w)
    prediction = unet(noisy, timesteps, encoder_hidden_states=encoder_hidden_states, **unet_kwargs).sample
    loss = denoising_loss(prediction, prediction_target(noise_scheduler, latents, noise, timesteps), reduction)
    if motion_loss_weight > 0.0:
        predicted = predicted_sample(noise_scheduler, noisy, prediction, timesteps)
        loss = loss + motion_loss_weight * motion_loss(predicted, latents, reduction)
    return loss


def sample_motion_control_timesteps(
    batch_size: int,
    generator: torch.Generator | None,
    num_train_timesteps: int = 1000,
    threshold: int = MOTION_CONTROL_TIMESTEP_THRESHOLD,
    p_high: float = 0.8,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """MotionCtrl's training timesteps: t ~ U{threshold, ..., T-1} with probability p_high, else U{0, ..., threshold-1}.

    Pass the U-Net's `motion_control_timestep_threshold` so that training biases toward the steps where the OMCM
    features are applied. Returns int64 `(batch_size,)`.
    """
    if not 0 < threshold < num_train_timesteps or not 0.0 <= p_high <= 1.0 or batch_size < 1:
        raise ValueError(
            f"sample_motion_control_timesteps: expected batch_size >= 1, 0 < threshold < {num_train_timesteps} and "
            f"p_high in [0, 1], got batch_size={batch_size}, threshold={threshold}, p_high={p_high}"
        )
    high = torch.rand(batch_size, generator=generator) < p_high
    u = torch.rand(batch_size, generator=generator)
    low_t = (u * threshold).long()  # in [0, threshold)
    high_t = threshold + (u * (num_train_timesteps - threshold)).long()  # in [threshold, T)
    return torch.where(high, high_t, low_t).clamp_(0, num_train_timesteps - 1).to(device)
