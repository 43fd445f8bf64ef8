"""Fidelity of a video to the true clip it should reproduce: pixels, motion direction and speed, smoke colour.

The video stage is fed a test window's true first frame and ψ; its video is compared with the window's true frames
(and so are the non-learned baselines beside it: the first frame frozen, the guides, the autoencoder's round trip):

- `psnr` / `ssim`: frames 1..F-1 against the truth's (frame 0 is the given first frame), mean over frames;
- `flow_direction`: cosine between the video's optical flow and the truth's own (OpenCV DIS between consecutive
  frames, `motion.optical_flow`), averaged over the pixels where the truth has smoke and moves (faster than
  `MIN_TRUTH_SPEED` px/frame); zero flow counts as 0, so a frozen video scores 0;
- `speed_ratio`: median flow speed inside the video's smoke / the same of the truth (1 = the truth's speed);
- `colour_error`: in the last frame, |mean colour of the video's smoke - mean colour of the truth's smoke|, max over
  RGB, in [0, 1] (each video's own smoke pixels);
- `frame0_psnr`: frame 0 against the first frame it was given.

Smoke pixels are those farther than `SMOKE_DISTANCE` (RGB, [0, 1] units) from the background the truth's first
frame shows (`sim.video_guide.estimate_background`), so coloured smoke of the same luminance as its background
counts too.
"""

from __future__ import annotations

import numpy as np
import torch

from smoke_video.eval.motion import optical_flow, to_gray_u8
from smoke_video.eval.psnr_ssim import psnr_per_frame, ssim_per_frame
from smoke_video.sim.video_guide import estimate_background


SMOKE_DISTANCE = 0.1  # RGB distance from the background above which a pixel shows smoke
MIN_TRUTH_SPEED = 0.05  # px/frame: slower truth pixels have no direction to follow
FIDELITY_KEYS = ("psnr", "ssim", "flow_direction", "speed_ratio", "colour_error", "frame0_psnr")


def _check_video(video: np.ndarray, name: str) -> np.ndarray:
    video = np.asarray(video, dtype=np.float32)
    if video.ndim != 4 or video.shape[-1] != 3 or video.shape[0] < 2:
        raise ValueError(f"{name}: expected frames (F >= 2, H, W, 3) in [0, 1], got shape {video.shape}")
    if not np.all(np.isfinite(video)):
        raise ValueError(f"{name}: expected finite values, got NaN or Inf")
    return video


def smoke_pixels(video: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(F, H, W) bool: pixels of `video` (F, H, W, 3) farther than `SMOKE_DISTANCE` from `background` (H, W, 3)."""
    return np.linalg.norm(video - background[None], axis=-1) > SMOKE_DISTANCE


def _median_speed(flow: np.ndarray, mask: np.ndarray) -> float:
    speeds = np.linalg.norm(flow, axis=-1)[mask]
    return float(np.median(speeds)) if speeds.size else 0.0


def video_fidelity(video: np.ndarray, truth: np.ndarray, first_frame: np.ndarray | None = None) -> dict[str, float]:
    """The measures of the module docstring for one video (F, H, W, 3) against its true clip (same shape), [0, 1].

    `first_frame` (H, W, 3): the frame the video was given (default the truth's frame 0).
    """
    video, truth = _check_video(video, "video"), _check_video(truth, "truth")
    if video.shape != truth.shape:
        raise ValueError(f"video_fidelity: expected the truth's shape {truth.shape}, got {video.shape}")
    first = truth[0] if first_frame is None else np.asarray(first_frame, dtype=np.float32)
    to_torch = lambda v: torch.from_numpy(np.ascontiguousarray(v.transpose(0, 3, 1, 2)))  # noqa: E731
    pred_t, ref_t = to_torch(video[1:]), to_torch(truth[1:])
    background = estimate_background(truth[0])
    truth_smoke, video_smoke = smoke_pixels(truth, background), smoke_pixels(video, background)
    flow_video = optical_flow(to_gray_u8(video))  # (F-1, H, W, 2)
    flow_truth = optical_flow(to_gray_u8(truth))
    truth_speed = np.linalg.norm(flow_truth, axis=-1)
    moving = truth_smoke[:-1] & (truth_speed > MIN_TRUTH_SPEED)
    if np.any(moving):
        f, g = flow_video[moving].astype(np.float64), flow_truth[moving].astype(np.float64)
        cos = np.sum(f * g, axis=1) / (np.linalg.norm(f, axis=1) * np.linalg.norm(g, axis=1) + 1e-12)
        direction = float(np.mean(cos))
    else:
        direction = float("nan")
    truth_median = _median_speed(flow_truth, truth_smoke[:-1])
    speed_ratio = _median_speed(flow_video, video_smoke[:-1]) / truth_median if truth_median > 0 else float("nan")
    last_video, last_truth = video_smoke[-1], truth_smoke[-1]
    if last_truth.any() and last_video.any():
        colour_error = float(np.max(np.abs(video[-1][last_video].mean(0) - truth[-1][last_truth].mean(0))))
    else:
        colour_error = float("nan") if not last_truth.any() else 1.0
    frame0 = psnr_per_frame(to_torch(video[:1]), to_torch(first[None]))
    return {
        "psnr": float(psnr_per_frame(pred_t, ref_t).mean()),
        "ssim": float(ssim_per_frame(pred_t, ref_t).mean()),
        "flow_direction": direction,
        "speed_ratio": float(speed_ratio),
        "colour_error": colour_error,
        "frame0_psnr": float(frame0.mean()),
    }
