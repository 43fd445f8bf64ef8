"""Validation metrics of the stage scripts on batched tensors (one value per sample).

- `psnr`: PSNR (dB) of images in [0, 1] (`smoke_video.eval.psnr_ssim`'s convention, capped there).

ψ is scored with `smoke_video.eval.psi_agreement` (Pearson, velocity cosine), as the benchmarks score it.
"""

from __future__ import annotations

import torch

from smoke_video.eval.psnr_ssim import psnr_per_frame


def _check(a: torch.Tensor, b: torch.Tensor, name: str) -> None:
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(
            f"{name}: expected two batches of one shape (B, ...), got {tuple(a.shape)} and {tuple(b.shape)}"
        )


def psnr(pred: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """PSNR (dB) per image of two (B, C, H, W) batches in [0, 1] -> (B,)."""
    _check(pred, ref, "psnr")
    return psnr_per_frame(pred.clamp(0, 1), ref.clamp(0, 1))
