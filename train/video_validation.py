"""Validation of the video stages: denoising loss on fixed noise, and generated videos scored against ψ.

- `validation_loss`: the training objective on encoded validation windows at fixed timesteps and noise (the same
  numbers at every validation, so the curve is not sampling noise).
- `generate_validation_videos`: the stage pipeline (`MotionControlVideoPipeline`) from each validation clip's first
  frame, prompt and condition; mp4s into `OUTPUT/validation/step-N/` (recorded as `videos`); scored with
  `smoke_video.eval`: frame 0's PSNR against the conditioning frame, and the optical-flow cosine of the video
  against the clip's ψ velocity (`eval.physics.video_physics`, DIS flow inside the smoke). With `controls=True`
  (the motion-control stage) the same clips are also generated with `motion_scale=0` and with another clip's condition:

  - `motion_cosine`: video(own ψ) vs own ψ — the target (target ≥ 0.35 and ≥ 0.10 above both controls);
  - `motion_cosine_scale0`: video(motion_scale=0) vs own ψ — what the first frame alone explains;
  - `motion_cosine_shuffled`: video(another clip's ψ) vs own ψ — low when the model follows the ψ it gets;
  - `motion_cosine_shuffled_follow`: video(another clip's ψ) vs that ψ — does it follow a ψ that does not fit
    the first frame;
  - `motion_cosine_ground_truth`: the clip itself vs its ψ — the ceiling (≈ 0.6 at 64²).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from diffusers.schedulers.scheduling_utils import SchedulerMixin

from smoke_video.eval.physics import video_physics
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.train.metrics import psnr
from smoke_video.train.motion_control_gain import GainWindows, other_clip_index, training_noise, window_indices
from smoke_video.train.objectives import video_loss
from smoke_video.train.validation import VALIDATION_IMAGES
from smoke_video.train.video_batch import READER_RANGES
from smoke_video.video_file import write_mp4


VALIDATION_TIMESTEPS = (100, 300, 500, 700, 900)


@torch.no_grad()
def validation_loss(
    unet: torch.nn.Module,
    adapter: torch.nn.Module | None,
    noise_scheduler: SchedulerMixin,
    windows: GainWindows,
    timesteps: Sequence[int] = VALIDATION_TIMESTEPS,
    seed: int = 0,
    batch_size: int = 8,
) -> dict[str, float]:
    """Mean training loss (the scheduler's target) over `windows` at each timestep, fixed noise from `seed`."""
    was_training = unet.training
    unet.eval()
    frames = windows.latents.shape[2]
    generator = torch.Generator().manual_seed(seed)
    per_t = {}
    try:
        for t in timesteps:
            noise = training_noise(unet, windows.latents.shape, generator).to(windows.latents.device)
            total = 0.0
            for start in range(0, len(windows), batch_size):
                rows = slice(start, min(len(windows), start + batch_size))
                features = None if adapter is None else adapter(windows.conditions[rows].to(adapter.dtype))
                losses = video_loss(
                    unet,
                    noise_scheduler,
                    windows.latents[rows],
                    windows.prompt_embeds[rows].repeat_interleave(frames, dim=0),
                    torch.full((rows.stop - rows.start,), int(t), dtype=torch.int64),
                    noise=noise[rows],
                    reduction="none",
                    first_frame_latents=windows.first_frame_latents[rows],
                    motion_control_features=features,
                )
                total += float(losses.sum())
            per_t[str(t)] = total / len(windows)
    finally:
        unet.train(was_training)
    return {"val_loss": sum(per_t.values()) / len(per_t), "val_loss_per_timestep": per_t}


def validation_clips(dataset: SmokeDataset, count: int) -> list[dict]:
    """`count` samples spread evenly over a "video" dataset, each with `other`: the index of another scene's clip."""
    indices = window_indices(len(dataset), count)
    clips = [dataset[i] for i in indices]
    scenes = [c["scene"] for c in clips]
    other = other_clip_index(scenes).tolist() if len(clips) >= 2 else [0] * len(clips)
    for clip, j in zip(clips, other):
        clip["other"] = j
    return clips


def _condition(clip: dict, condition: str) -> torch.Tensor:
    """A clip's condition as the pipeline's `psi_images`: (1, c, F, H, W) in [0, 1]."""
    low, high = READER_RANGES[condition]
    images = (clip[condition].float() - low) / (high - low)  # (F, c, H, W)
    return images.clamp(0, 1).permute(1, 0, 2, 3)[None]  # (1, c, F, H, W)


def _to_uint8(video: np.ndarray) -> np.ndarray:
    return np.clip(np.round(video * 255.0), 0, 255).astype(np.uint8)


def _cosine(video: np.ndarray, psi: np.ndarray) -> float:
    return video_physics(video, psi)["motion_cosine"]


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return sum(finite) / len(finite) if finite else float("nan")


@torch.no_grad()
def generate_validation_videos(
    pipe,
    clips: list[dict],
    condition: str,
    output_dir: str | os.PathLike,
    step: int,
    controls: bool = False,
    num_inference_steps: int = 25,
    guidance_scale: float = 7.5,
    seed: int = 0,
    fps: int = 8,
) -> dict[str, Any]:
    """Generate each clip's video (and, with `controls`, its two controls), write mp4s into
    `output_dir/validation/step-N/` (recorded as `videos`), score them."""
    variants = {"own": {}}
    if controls:
        variants.update(scale0={"motion_scale": 0.0}, shuffled={})
    scores: dict[str, list[float]] = {
        k: []
        for k in ("psnr0", "own", "scale0", "shuffled", "shuffled_follow", "ground_truth")
        if controls or k in ("psnr0", "own", "ground_truth")
    }
    folder = Path(output_dir) / VALIDATION_IMAGES / f"step-{step}"
    folder.mkdir(parents=True, exist_ok=True)
    for i, clip in enumerate(clips):
        frames = clip["video"].shape[0]
        height, width = clip["video"].shape[-2:]
        first = (clip["first_frame"][None].float() + 1.0) / 2.0  # (1, 3, H, W) in [0, 1]
        psi = clip["psi"][:, 0].numpy()  # (F, H, W)
        truth = ((clip["video"].float() + 1.0) / 2.0).permute(0, 2, 3, 1).numpy()  # (F, H, W, 3)
        scores["ground_truth"].append(_cosine(truth, psi))
        for name, kwargs in variants.items():
            source = clips[clip["other"]] if name == "shuffled" else clip
            video = pipe(
                clip["prompt"],
                first_frame=first,
                psi_images=_condition(source, condition),
                psi=source["psi"][0, 0],
                num_frames=frames,
                height=height,
                width=width,
                num_inference_steps=num_inference_steps,
                guidance_scale=guidance_scale,
                generator=torch.Generator().manual_seed(seed + i),
                output_type="np",
                **kwargs,
            ).frames[0]  # (F, H, W, 3) in [0, 1]
            write_mp4(folder / f"clip{i}_{name}.mp4", _to_uint8(video), fps)
            scores[name].append(_cosine(video, psi))
            if name == "own":
                frame0 = torch.from_numpy(video[0]).permute(2, 0, 1)[None]  # (1, 3, H, W)
                scores["psnr0"].append(float(psnr(frame0, first)))
            if name == "shuffled":
                scores["shuffled_follow"].append(_cosine(video, source["psi"][:, 0].numpy()))
        write_mp4(folder / f"clip{i}_ground_truth.mp4", _to_uint8(truth), fps)
    metrics = {"frame0_psnr": _mean(scores.pop("psnr0")), "validation_videos": len(clips)}
    for name, values in scores.items():
        metrics["motion_cosine" if name == "own" else f"motion_cosine_{name}"] = _mean(values)
    metrics["videos"] = str(folder.relative_to(output_dir))
    return metrics
