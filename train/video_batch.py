"""A batch of the dataset reader's "video" kind -> the inputs of `UNetMotionControlModel` and its OMCM.

Shared by `train_video.py`, `train_motion_control.py` and `motion_control_gain.py`, so that training, the G metric
and validation see one encoding:

- frames (B, F, 3, H, W) in [-1, 1] -> scaled VAE latents (B, C, F, h, w) through `latents.encode_video_frames`,
  the pipelines' own encoding: the latent *mean* (no sampling noise), scaling and shift factors applied;
- frame 0's latent (B, C, h, w) is the first-frame condition (PIA-style), taken from the same encoding; with
  `guide="advected"` the condition is (B, C, F, h, w) instead: frame 0 carried f frames along its ψ's flow
  (`smoke_video.psi_advection`), encoded the same way (frame 0 of it is frame 0's latent); with `guide="physics"`
  frame 0's smoke simulated under its ψ's guidance and buoyancy (`sim.video_guide`), taken from the batch's
  `guide` frames when a `PhysicsGuideCache` put them there, else simulated here;
- prompts -> CLIP embeddings repeated per frame (B * F, L, D), the layout `UNetMotionModel` expects; an empty
  prompt is the unconditional embedding (classifier-free guidance dropout);
- the OMCM condition -> (B, c, F, H, W) in [0, 1] through `adapter_input_from_frames`: `psi_image` (the reader's
  per-frame ψ colour maps, each by its own max |ψ|) or `sketch` (the per-frame streamline sketches).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from diffusers import AutoencoderKL
from transformers import CLIPTextModel, CLIPTokenizer

from smoke_video.models.motion_control_adapter import CONDITIONS, adapter_input_from_frames
from smoke_video.pipelines.latents import encode_video_frames
from smoke_video.psi_advection import advect_image, flow_from_psi
from smoke_video.sim.video_guide import PhysicsGuideSettings, physics_guide_frames


READER_RANGES = {"psi_image": (-1.0, 1.0), "sketch": (0.0, 1.0)}  # value range of each condition in the reader


@dataclass
class VideoInputs:
    """Encoded inputs of one batch of clips."""

    latents: torch.Tensor  # (B, C, F, h, w) scaled VAE latents (with `residual`: minus the guide's)
    first_frame_latents: torch.Tensor  # (B, C, h, w) = latents[:, :, 0], or (B, C, F, h, w): the advected guide
    prompt_embeds: torch.Tensor  # (B * F, L, D)
    conditions: torch.Tensor | None  # (B, c, F, H, W) in [0, 1], None when no condition was asked for


@torch.no_grad()
def encode_prompts(
    tokenizer: CLIPTokenizer, text_encoder: CLIPTextModel, prompts: list[str], device: torch.device | str
) -> torch.Tensor:
    """CLIP last hidden states (B, L, D) of `prompts`, padded to the tokenizer's max length (as the pipelines do)."""
    tokens = tokenizer(
        list(prompts),
        padding="max_length",
        max_length=tokenizer.model_max_length,
        truncation=True,
        return_tensors="pt",
    )
    return text_encoder(tokens.input_ids.to(device))[0]


@torch.no_grad()
def advected_guide_latents(
    vae: AutoencoderKL, first_frame: torch.Tensor, psi: torch.Tensor, num_frames: int, frames_per_unit: float
) -> torch.Tensor:
    """First frames (B, 3, H, W) in [-1, 1] carried along ψ (B, H, W)'s flow -> scaled latents (B, C, F, h, w)."""
    frames = advect_image(first_frame, flow_from_psi(psi), num_frames, frames_per_unit)  # (B, 3, F, H, W)
    return encode_video_frames(vae, frames.permute(0, 2, 1, 3, 4).clamp(-1.0, 1.0))


def physics_guide_video(
    first_frame: torch.Tensor, psi: torch.Tensor, num_frames: int, settings: PhysicsGuideSettings
) -> torch.Tensor:
    """First frames (B, 3, H, W) in [-1, 1] simulated under ψ (B, H, W) -> guide frames (B, F, 3, H, W) in [-1, 1]."""
    images = ((first_frame.float().cpu() + 1.0) / 2.0).clamp(0.0, 1.0).permute(0, 2, 3, 1).numpy()
    videos = [
        physics_guide_frames(image, field.cpu().numpy(), num_frames, settings) for image, field in zip(images, psi)
    ]
    return torch.from_numpy(np.stack(videos)).permute(0, 1, 4, 2, 3) * 2.0 - 1.0


@torch.no_grad()
def physics_guide_latents(
    vae: AutoencoderKL, first_frame: torch.Tensor, psi: torch.Tensor, num_frames: int, settings: PhysicsGuideSettings
) -> torch.Tensor:
    """`physics_guide_video` -> scaled latents (B, C, F, h, w)."""
    return encode_video_frames(vae, physics_guide_video(first_frame, psi, num_frames, settings))


def condition_images(batch: dict, condition: str) -> torch.Tensor:
    """The OMCM input of a reader batch: `batch[condition]` (B, F, c, H, W) -> (B, c, F, H, W) in [0, 1]."""
    if condition not in CONDITIONS:
        raise ValueError(f"condition: expected one of {sorted(CONDITIONS)}, got {condition!r}")
    if condition not in batch:
        raise ValueError(f"condition: expected the batch to hold {condition!r}, got keys {sorted(batch)}")
    return adapter_input_from_frames(batch[condition], value_range=READER_RANGES[condition])


def drop_prompts(prompts: list[str], probability: float, generator: torch.Generator | None = None) -> list[str]:
    """Replace each prompt by "" with `probability` (classifier-free guidance training, Ho & Salimans 2022).

    Draws from `generator`, or from the global RNG (restored on resume) without one."""
    if probability <= 0.0:
        return list(prompts)
    keep = torch.rand(len(prompts), generator=generator) >= probability
    return [p if k else "" for p, k in zip(prompts, keep.tolist())]


@torch.no_grad()
def encode_video_batch(
    batch: dict,
    vae: AutoencoderKL,
    tokenizer: CLIPTokenizer,
    text_encoder: CLIPTextModel,
    condition: str | None = None,
    prompts: list[str] | None = None,
    guide: str = "static",
    frames_per_unit: float = 1.0,
    physics: dict | None = None,
    static_rows: torch.Tensor | None = None,
    residual: bool = False,
) -> VideoInputs:
    """Encode one reader batch; `prompts` overrides `batch["prompt"]` (e.g. after `drop_prompts`).

    `guide` / `frames_per_unit` / `physics`: the U-Net's `first_frame_guide`, `guide_frames_per_unit` and
    `physics_guide` settings (see the module doc). `static_rows` (B,) bool: clips whose guide is replaced by the
    first frame repeated (guide dropout: the OMCM must then give the motion alone). `residual` (the U-Net's
    `residual_to_guide`): `latents` are then the clip's residual to its guide, z - z_guide (zero at frame 0).
    """
    latents = encode_video_frames(vae, batch["video"])
    num_frames = latents.shape[2]
    if guide == "static":
        first = latents[:, :, 0].clone()
    elif guide == "advected":
        first = advected_guide_latents(vae, batch["video"][:, 0], batch["psi"][:, 0, 0], num_frames, frames_per_unit)
    elif guide == "physics":
        if "guide" in batch:
            first = encode_video_frames(vae, batch["guide"])
        else:
            settings = PhysicsGuideSettings.from_dict(dict(physics or {}))
            first = physics_guide_latents(vae, batch["video"][:, 0], batch["psi"][:, 0, 0], num_frames, settings)
    else:
        raise ValueError(f"guide: expected 'static', 'advected' or 'physics', got {guide!r}")
    if static_rows is not None and guide != "static" and bool(static_rows.any()):
        first = first.clone()
        first[static_rows.to(first.device)] = latents[static_rows.to(latents.device), :, :1].expand(
            -1, -1, num_frames, -1, -1
        )
    if residual:
        latents = latents - (first if first.ndim == 5 else first[:, :, None])
    prompts = list(batch["prompt"]) if prompts is None else prompts
    embeds = encode_prompts(tokenizer, text_encoder, prompts, latents.device)  # (B, L, D)
    conditions = None if condition is None else condition_images(batch, condition).to(latents.device)
    return VideoInputs(
        latents=latents,
        first_frame_latents=first,
        prompt_embeds=embeds.repeat_interleave(num_frames, dim=0),  # (B * F, L, D)
        conditions=conditions,
    )
