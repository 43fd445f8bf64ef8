"""PSNR and SSIM per frame, averaged per video (pure functions on tensors).

Conventions (stated in every report): frames are RGB in [0, 1] (data range 1.0); SSIM uses
a Gaussian window of size 11 with sigma 1.5, K1 = 0.01, K2 = 0.03 (Wang et al. 2004), the
mean over channels and over the valid (border-cropped) SSIM map, as torchmetrics computes it.
PSNR of a frame with MSE below `PSNR_MSE_FLOOR` (identical up to rounding) is capped at
`PSNR_CAP_DB` so that means and standard deviations across videos stay finite.
"""

from __future__ import annotations

import torch
from torchmetrics.functional.image import structural_similarity_index_measure


DATA_RANGE = 1.0  # frames are compared in [0, 1]
SSIM_WINDOW = 11  # Gaussian window size (pixels)
SSIM_SIGMA = 1.5  # Gaussian window standard deviation (pixels)
PSNR_CAP_DB = 100.0  # PSNR reported for identical frames (MSE <= 1e-10)
PSNR_MSE_FLOOR = DATA_RANGE**2 * 10.0 ** (-PSNR_CAP_DB / 10.0)


def _check_pair(pred: torch.Tensor, ref: torch.Tensor, name: str) -> None:
    if pred.shape != ref.shape or pred.ndim != 4:
        raise ValueError(
            f"{name}: expected two videos of the same shape (F, C, H, W), got {tuple(pred.shape)} and {tuple(ref.shape)}"
        )


def psnr_per_frame(pred: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """PSNR (dB) of each frame of two (F, C, H, W) videos in [0, 1], capped at PSNR_CAP_DB; returns (F,)."""
    _check_pair(pred, ref, "psnr_per_frame")
    mse = (pred.double() - ref.double()).pow(2).mean(dim=(1, 2, 3))  # (F,)
    mse = mse.clamp_min(PSNR_MSE_FLOOR)
    return (10.0 * torch.log10(DATA_RANGE**2 / mse)).float()


def ssim_per_frame(pred: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """SSIM (Wang et al. 2004; Gaussian 11x11, sigma 1.5, data range 1) of each frame of (F, C, H, W) videos; returns (F,)."""
    _check_pair(pred, ref, "ssim_per_frame")
    if min(pred.shape[-2:]) < SSIM_WINDOW:
        raise ValueError(f"ssim_per_frame: expected frames of at least {SSIM_WINDOW} px, got {tuple(pred.shape[-2:])}")
    _, ssim_map = structural_similarity_index_measure(
        pred.float(),
        ref.float(),
        gaussian_kernel=True,
        sigma=SSIM_SIGMA,
        kernel_size=SSIM_WINDOW,
        data_range=DATA_RANGE,
        reduction="none",
        return_full_image=True,
    )  # (F, C, H, W)
    pad = (SSIM_WINDOW - 1) // 2
    return ssim_map[..., pad:-pad, pad:-pad].mean(dim=(1, 2, 3)).float()


def psnr_video(pred: torch.Tensor, ref: torch.Tensor) -> float:
    """Per-frame PSNR averaged over the video's frames (dB)."""
    return float(psnr_per_frame(pred, ref).mean())


def ssim_video(pred: torch.Tensor, ref: torch.Tensor) -> float:
    """Per-frame SSIM averaged over the video's frames."""
    return float(ssim_per_frame(pred, ref).mean())
