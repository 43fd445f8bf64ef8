"""Validation metrics of the stage scripts, pure functions on batched tensors (one value per sample).

- `pearson`: correlation of two fields per sample (ψ reconstruction and sketch -> ψ; Table targets of issue 10).
- `velocity_cosine`: whole-field cosine of the velocities two stream functions imply, u = ∂ψ/∂y, v = −∂ψ/∂x
  (y up; central differences), Σ(u·û) / (‖u‖ ‖û‖) over the whole image — direction and relative speed.
- `psnr`: PSNR (dB) of images in [0, 1] (`smoke_video.eval.psnr_ssim`'s convention, capped there).
"""

from __future__ import annotations

import torch

from smoke_video.eval.psnr_ssim import psnr_per_frame


def _check(a: torch.Tensor, b: torch.Tensor, name: str) -> None:
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(
            f"{name}: expected two batches of one shape (B, ...), got {tuple(a.shape)} and {tuple(b.shape)}"
        )


def pearson(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Pearson correlation per sample of two (B, ...) batches -> (B,); 0 where either field is constant."""
    _check(a, b, "pearson")
    x = a.flatten(1).double()
    y = b.flatten(1).double()
    x = x - x.mean(1, keepdim=True)
    y = y - y.mean(1, keepdim=True)
    denom = (x.norm(dim=1) * y.norm(dim=1)).clamp_min(eps)
    return ((x * y).sum(1) / denom).float()


def psi_velocity(psi: torch.Tensor) -> torch.Tensor:
    """ψ (B, 1, H, W) or (B, H, W), row 0 = top -> velocity (B, 2, H, W) in cells: u = ∂ψ/∂y, v = −∂ψ/∂x, y up."""
    if psi.ndim == 4:
        psi = psi[:, 0]
    if psi.ndim != 3:
        raise ValueError(f"psi_velocity: expected psi (B, 1, H, W) or (B, H, W), got {tuple(psi.shape)}")
    d_row, d_col = torch.gradient(psi.double(), dim=(1, 2))  # rows grow downward, so ∂/∂y = -∂/∂row
    return torch.stack([-d_row, -d_col], dim=1).float()  # (B, 2, H, W): u, v


def velocity_cosine(psi_pred: torch.Tensor, psi_true: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Whole-field cosine of the velocities of two stream functions, per sample -> (B,)."""
    _check(psi_pred, psi_true, "velocity_cosine")
    a = psi_velocity(psi_pred).flatten(1).double()
    b = psi_velocity(psi_true).flatten(1).double()
    return ((a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1)).clamp_min(eps)).float()


def psnr(pred: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """PSNR (dB) per image of two (B, C, H, W) batches in [0, 1] -> (B,)."""
    _check(pred, ref, "psnr")
    return psnr_per_frame(pred.clamp(0, 1), ref.clamp(0, 1))
