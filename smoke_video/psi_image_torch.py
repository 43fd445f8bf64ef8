"""ψ's rainbow colormap in torch (the OMCM input), equal to `smoke_video.psi_image.psi_to_rgb(psi) / 255`.

The NumPy functions of `smoke_video.psi_image` are the reference (tests/test_core.py compares the two); this one
keeps a generated ψ on its device, so the stream pipeline colour-maps its output without a round trip through
NumPy and uint8. Same convention: symmetric normalisation by max |ψ| of each sample (1 for an all-zero field),
0 -> the colormap's middle, +max -> red, -max -> blue, and the 256 levels per channel of the uint8 images.
"""

from __future__ import annotations

import math

import torch


def rainbow(x: torch.Tensor) -> torch.Tensor:
    """Matplotlib's `rainbow` colormap in closed form: x (B, 1, H, W) in [0, 1] -> RGB (B, 3, H, W) in [0, 1]."""
    x = x.float().clamp(0.0, 1.0)
    r = (2.0 * x - 0.5).abs().clamp(0.0, 1.0)
    g = torch.sin(math.pi * x)
    b = torch.cos(0.5 * math.pi * x)
    return torch.cat([r, g, b], dim=1)


def psi_to_rgb(psi: torch.Tensor) -> torch.Tensor:
    """Colour a batch of stream functions (B, 1, H, W), each by its own max |ψ|: float RGB (B, 3, H, W) in [0, 1]."""
    if psi.ndim != 4 or psi.shape[1] != 1:
        raise ValueError(f"psi_to_rgb: expected a stream function batch (B, 1, H, W), got {tuple(psi.shape)}")
    psi = psi.float()
    if not bool(torch.isfinite(psi).all()):
        raise ValueError("psi_to_rgb: expected a finite stream function, got NaN or Inf values")
    vmax = psi.abs().amax(dim=(1, 2, 3), keepdim=True)  # (B, 1, 1, 1)
    vmax = torch.where(vmax > 0, vmax, torch.ones_like(vmax))
    rgb = rainbow(0.5 + 0.5 * psi / vmax)
    return torch.round(rgb * 255.0) / 255.0  # the uint8 levels of `smoke_video.psi_image.psi_to_rgb`
