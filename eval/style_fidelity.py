"""How well a restyled frame matches a procedural style's exact answer, and whether it kept the smoke's shape.

A procedural style (`sim/procedural_style.py`) has an exact answer for any frame, `style(frame)`, so the style
step is measured against it: PSNR / SSIM (`psnr_ssim`, frames in [0, 1]) of the styled frame vs `style(frame)`,
beside the same for the unstyled frame and for img2img without the LoRA (the floors). The smoke's shape is the
smoke mask of a frame: the pixels whose RGB distance from the frame's own fitted background
(`video_guide.estimate_background`) exceeds `MASK_FRACTION` of that frame's largest distance. Relative, so a style
that changes the smoke's contrast or the background (ink on paper) keeps the mask of an unchanged shape.
"""

from __future__ import annotations

import numpy as np
import torch

from smoke_video.eval.psnr_ssim import psnr_per_frame, ssim_per_frame
from smoke_video.sim.video_guide import background_distance


MASK_FRACTION = 0.25  # of the frame's largest distance from its background


def smoke_mask(rgb: np.ndarray, fraction: float = MASK_FRACTION) -> np.ndarray:
    """(H, W) bool: the smoke of an (H, W, 3) frame in [0, 1] (see the module docstring)."""
    rgb = np.asarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"smoke_mask: expected an (H, W, 3) frame, got shape {rgb.shape}")
    distance = background_distance(rgb)
    return distance > fraction * max(float(distance.max()), 1e-6)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two smoke masks (1.0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def _tensor(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(frames, dtype=np.float32)).permute(0, 3, 1, 2)


def style_scores(frames: np.ndarray, targets: np.ndarray) -> dict[str, list[float]]:
    """Per frame PSNR (dB) and SSIM of (N, H, W, 3) frames in [0, 1] vs their (N, H, W, 3) targets."""
    if frames.shape != targets.shape or frames.ndim != 4:
        raise ValueError(f"style_scores: expected two (N, H, W, 3) stacks, got {frames.shape} and {targets.shape}")
    pred, ref = _tensor(frames), _tensor(targets)
    return {"psnr": psnr_per_frame(pred, ref).tolist(), "ssim": ssim_per_frame(pred, ref).tolist()}


def shape_kept(styled: np.ndarray, unstyled: np.ndarray) -> list[float]:
    """Per frame IoU of the smoke masks of (N, H, W, 3) styled and unstyled frames."""
    return [mask_iou(smoke_mask(a), smoke_mask(b)) for a, b in zip(styled, unstyled)]
