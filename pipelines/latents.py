"""Latent conventions shared by our latent diffusion pipelines and their training: the VAE latent scale, the
sketch condition encoding, the condition concatenation, the scheduler step's extra kwargs and the initial noise."""

from __future__ import annotations

import inspect

import torch
from diffusers import AutoencoderKL
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils.torch_utils import randn_tensor

from smoke_video.psi_advection import flow_from_psi, trace_back


def scale_latents(vae: AutoencoderKL, latents: torch.Tensor) -> torch.Tensor:
    """Raw VAE latents -> the diffusion model's scale: (z - shift) * scaling_factor (Rombach et al. 2022)."""
    shift = getattr(vae.config, "shift_factor", None) or 0.0  # absent from older configs
    return (latents - shift) * vae.config.scaling_factor


def encode_sketch_condition(
    cond_vae: AutoencoderKL, sketch: torch.Tensor, device: torch.device | str | None = None
) -> torch.Tensor:
    """Sketch (B, 1, H, W) in [0, 1] -> scaled condition latent (B, Cc, h, w): E_s's posterior mode of 2 x - 1.

    The one condition encoding of the sketch stages: their pipelines, their training and its blank sketch (zeros).
    `device`: where the sketch is encoded (default the condition autoencoder's).
    """
    pixels = (sketch * 2.0 - 1.0).to(device=cond_vae.device if device is None else device, dtype=cond_vae.dtype)
    return scale_latents(cond_vae, cond_vae.encode(pixels).latent_dist.mode())


@torch.no_grad()
def encode_video_frames(vae: AutoencoderKL, video: torch.Tensor, chunk: int = 64) -> torch.Tensor:
    """Frames (B, F, 3, H, W) in [-1, 1] -> scaled latent means (B, C, F, h, w), `chunk` frames per VAE call.

    The one frame encoding of the video model: its training clips, its first-frame condition and the advected
    guide (pipelines and `train.video_batch` alike). The mean, not a posterior sample: a deterministic condition.
    """
    if video.ndim != 5 or video.shape[2] != 3:
        raise ValueError(f"encode_video_frames: expected frames (B, F, 3, H, W), got {tuple(video.shape)}")
    batch, frames = video.shape[:2]
    flat = video.reshape(batch * frames, *video.shape[2:]).to(device=vae.device, dtype=vae.dtype)  # (B * F, 3, H, W)
    means = torch.cat([vae.encode(flat[i : i + chunk]).latent_dist.mode() for i in range(0, flat.shape[0], chunk)])
    latents = scale_latents(vae, means)  # (B * F, C, h, w)
    return latents.reshape(batch, frames, *latents.shape[1:]).permute(0, 2, 1, 3, 4).contiguous()  # (B, C, F, h, w)


def unscale_latents(vae: AutoencoderKL, latents: torch.Tensor) -> torch.Tensor:
    """Inverse of `scale_latents`: z / scaling_factor + shift."""
    shift = getattr(vae.config, "shift_factor", None) or 0.0
    return latents / vae.config.scaling_factor + shift


def concat_condition(noisy_latents: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
    """Concatenate the condition latent to the noisy latent along channels: (B, C, h, w) + (B, Cc, h, w).

    The input convention of the condition-concatenated LDM U-Nets (sketch -> ψ, masked sketch -> first frame),
    the same at inference and in training.
    """
    if noisy_latents.shape[0] != cond_latents.shape[0] or noisy_latents.shape[2:] != cond_latents.shape[2:]:
        raise ValueError(
            "concat_condition: expected latents and condition latents with the same batch and spatial size, "
            f"got {tuple(noisy_latents.shape)} and {tuple(cond_latents.shape)}"
        )
    return torch.cat([noisy_latents, cond_latents.to(noisy_latents.dtype)], dim=1)  # (B, C + Cc, h, w)


# Adapted from diffusers.pipelines.stable_diffusion.StableDiffusionPipeline.prepare_extra_step_kwargs (a function
# of the scheduler instead of a method, so that every pipeline here shares one copy).
def extra_step_kwargs(
    scheduler: SchedulerMixin, generator: torch.Generator | list[torch.Generator] | None, eta: float
) -> dict:
    """`eta` (DDIM's η) and `generator` for `scheduler.step`, each only if that scheduler's `step` accepts it."""
    accepted = set(inspect.signature(scheduler.step).parameters)
    kwargs: dict = {}
    if "eta" in accepted:
        kwargs["eta"] = eta
    if "generator" in accepted:
        kwargs["generator"] = generator
    return kwargs


def initial_noise(
    shape: tuple[int, ...],
    scheduler: SchedulerMixin,
    generator: torch.Generator | list[torch.Generator] | None,
    latents: torch.Tensor | None,
    dtype: torch.dtype,
    device: torch.device,
) -> torch.Tensor:
    """Starting latents of `shape`: `randn_tensor(generator=...)` or the given `latents`, times `init_noise_sigma`."""
    batch_size = shape[0]
    if isinstance(generator, list) and len(generator) != batch_size:
        raise ValueError(f"generator: expected {batch_size} generators (one per sample), got {len(generator)}")
    if latents is None:
        latents = randn_tensor(shape, generator=generator, device=device, dtype=dtype)
    elif latents.shape[0] != batch_size:
        raise ValueError(f"latents: expected a batch of {batch_size}, got {latents.shape[0]}")
    else:
        latents = latents.to(device=device, dtype=dtype)
    return latents * scheduler.init_noise_sigma


def mixed_video_noise(
    shape: tuple[int, ...],
    correlation: float,
    generator: torch.Generator | list[torch.Generator] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Gaussian video noise `(B, C, F, h, w)` whose frames correlate by `correlation` (PYoCo's mixed noise prior).

    ε_f = √c ε_shared + √(1 − c) ε_f,ind (Ge et al. 2023, "Preserve Your Own Correlation"): every frame is still
    N(0, I), two frames correlate by c. With c = 0 it is i.i.d. noise drawn exactly as `randn_tensor(shape)` draws
    it. The frame differences of the noisy latents then carry 1 / (1 − c) times the signal-to-noise ratio of
    i.i.d. noise, so a model sees (and a sampler keeps) the small frame-to-frame motion of smoke instead of flicker.
    """
    if len(shape) != 5:
        raise ValueError(f"mixed_video_noise: expected a video shape (B, C, F, h, w), got {tuple(shape)}")
    if not 0.0 <= correlation < 1.0:
        raise ValueError(f"mixed_video_noise: expected a correlation in [0, 1), got {correlation}")
    independent = randn_tensor(tuple(shape), generator=generator, device=torch.device(device), dtype=dtype)
    if correlation == 0.0:
        return independent
    b, c, _, h, w = shape
    shared = randn_tensor((b, c, 1, h, w), generator=generator, device=torch.device(device), dtype=dtype)
    return correlation**0.5 * shared + (1.0 - correlation) ** 0.5 * independent


def warped_video_noise(
    shape: tuple[int, ...],
    correlation: float,
    flow: torch.Tensor,
    generator: torch.Generator | list[torch.Generator] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """`mixed_video_noise` whose shared part moves along `flow` (B, h, w, 2), cells per frame: noise warped by the flow.

    The idea of Go-with-the-Flow (Burgert et al., CVPR 2025): the noise of frame f is the noise of frame 0 carried
    along the motion, so the sampler's starting point already moves as the video should. Here the carrying is a
    nearest-cell copy from the back-traced position (`trace_back`), wrapped periodically at the borders: every value
    is still one N(0, 1) draw, so each frame keeps unit variance exactly, and a uniform flow of whole cells moves the
    shared noise by exactly that many cells per frame. (Go-with-the-Flow's own warping also keeps neighbouring cells
    independent where the flow compresses; the nearest-cell copy repeats a value there.) Drawn as `mixed_video_noise`
    draws, so a zero flow gives exactly its noise.
    """
    if len(shape) != 5:
        raise ValueError(f"warped_video_noise: expected a video shape (B, C, F, h, w), got {tuple(shape)}")
    if not 0.0 <= correlation < 1.0:
        raise ValueError(f"warped_video_noise: expected a correlation in [0, 1), got {correlation}")
    b, c, f, h, w = shape
    if tuple(flow.shape) != (b, h, w, 2) or not bool(torch.isfinite(flow).all()):
        raise ValueError(f"warped_video_noise: expected a finite flow {(b, h, w, 2)}, got {tuple(flow.shape)}")
    independent = randn_tensor(tuple(shape), generator=generator, device=torch.device(device), dtype=dtype)
    if correlation == 0.0:
        return independent
    shared = randn_tensor((b, c, 1, h, w), generator=generator, device=torch.device(device), dtype=dtype)
    positions = trace_back(flow.to(torch.device(device)), f)  # (B, F, h, w, 2)
    cols = torch.round(positions[..., 0]).long() % w
    rows = torch.round(positions[..., 1]).long() % h
    index = (rows * w + cols).reshape(b, 1, f * h * w).expand(-1, c, -1)  # (B, C, F * h * w)
    moved = torch.gather(shared.reshape(b, c, h * w), 2, index).reshape(b, c, f, h, w)
    return correlation**0.5 * moved + (1.0 - correlation) ** 0.5 * independent


def latent_flow(psi: torch.Tensor, pixels_per_frame: float, scale_factor: int) -> torch.Tensor:
    """ψ (B, H, W) (physical, image layout) -> its flow in latent cells per video frame (B, h, w, 2) = (dx, drow).

    The image flow (`psi_advection.flow_from_psi`, pixels per unit of ψ's time) averaged over each latent cell's
    `scale_factor` x `scale_factor` pixels, times `pixels_per_frame`, divided by `scale_factor`: what
    `warped_video_noise` moves the noise with, in training and in the pipeline alike.
    """
    flow = flow_from_psi(psi).permute(0, 3, 1, 2)  # (B, 2, H, W)
    flow = torch.nn.functional.avg_pool2d(flow, scale_factor) * (float(pixels_per_frame) / scale_factor)
    return flow.permute(0, 2, 3, 1).contiguous()
