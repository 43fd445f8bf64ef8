"""The style step's smoke matte: where the unstyled frame is background, the styled frame is its own background.

A style changes the smoke and the paper it is drawn on, never where the smoke is. One img2img step through a 4×
autoencoder leaves a faint ring round every plume (the LoRA's estimate is a mean, and a decoder smears a dark
stroke on white paper by a pixel), and on 64² plumes of about 65 pixels that ring is a third of the smoke's area.
The matte holds the step to the smoke, as diffusers' inpainting pipelines paste the untouched image outside their
mask (`VaeImageProcessor.apply_overlay`), except that outside the smoke the *styled* frame's own background (its
paper) is kept, since a style may change the background too.

The matte of an unstyled frame (B, 3, H, W) in [0, 1]: its per pixel RGB distance from its fitted background
(`sim.video_guide.estimate_background`: the renderer's vertical gradient), relative to the frame's largest distance
(floored at `MIN_CONTRAST`, so a frame without smoke stays background), ramped from 0 at `low` to 1 at `high`.
The held frame is `matte x styled + (1 - matte) x background(styled)`. The shipped styles record their range in
their `style.json` (`smoke_matte`: [0.02, 0.1], chosen on the val split, BENCHMARKS.md "Style step"); the exact
style answers held to that matte lose nothing visible (PSNR 62-72 dB vs themselves), so the matte removes only what
the exact answer does not have.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from smoke_video.sim.video_guide import background_distance, estimate_background


# RGB distance: the floor of the largest distance the matte is relative to, so in a frame without smoke its noise
# (distances of a few thousandths) stays background rather than being stretched to the frame's full range
MIN_CONTRAST = 0.05


def check_smoke_matte(value: object, name: str = "smoke_matte") -> tuple[float, float] | None:
    """`value` as (low, high) with 0 <= low < high <= 1, or None (no matte); anything else is a ValueError."""
    if value is None:
        return None
    if (
        not isinstance(value, Sequence)
        or isinstance(value, str)
        or len(value) != 2
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        or not 0.0 <= value[0] < value[1] <= 1.0
    ):
        raise ValueError(f"{name}: expected None or two numbers 0 <= low < high <= 1, got {value!r}")
    return float(value[0]), float(value[1])


def _hwc(frames: torch.Tensor) -> np.ndarray:
    return frames.detach().permute(0, 2, 3, 1).float().cpu().numpy()


def smoke_matte(frames: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """(B, 1, H, W) in [0, 1]: 1 on the smoke of (B, 3, H, W) frames in [0, 1], 0 on their background."""
    if frames.ndim != 4 or frames.shape[1] != 3:
        raise ValueError(f"smoke_matte: expected frames (B, 3, H, W), got {tuple(frames.shape)}")
    low, high = check_smoke_matte((low, high))
    mattes = []
    for rgb in _hwc(frames):
        distance = background_distance(rgb)
        relative = distance / max(float(distance.max()), MIN_CONTRAST)
        mattes.append(np.clip((relative - low) / (high - low), 0.0, 1.0))
    return torch.from_numpy(np.stack(mattes)[:, None]).to(frames.device, frames.dtype)


def hold_to_smoke(styled: torch.Tensor, unstyled: torch.Tensor, matte_range: Sequence[float]) -> torch.Tensor:
    """Styled frames (B, 3, H, W) in [0, 1], each its own background wherever its unstyled frame's matte is 0."""
    if styled.shape != unstyled.shape:
        raise ValueError(
            f"hold_to_smoke: expected styled and unstyled frames of one shape, got {tuple(styled.shape)} and "
            f"{tuple(unstyled.shape)}"
        )
    matte = smoke_matte(unstyled, *matte_range).to(styled.device, styled.dtype)
    background = torch.from_numpy(np.stack([estimate_background(rgb) for rgb in _hwc(styled)]))
    background = background.permute(0, 3, 1, 2).to(styled.device, styled.dtype)
    return matte * styled + (1.0 - matte) * background
