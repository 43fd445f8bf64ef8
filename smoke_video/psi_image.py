"""Stream function <-> image conventions shared by the dataset, the pipelines and evaluation.

Conventions (see README, "Conventions"):
- Every field handed between sub-packages is an image-layout array: shape (..., H, W),
  row 0 is the *top* of the picture, column 0 the left. The simulator works y-up inside
  `smoke_video.sim` and flips at its boundary.
- psi is sampled at pixel centres in physical units of (velocity x cells); in a y-up frame
  u = dpsi/dy, v = -dpsi/dx (Dissertation eq. 3.24).
- The psi image (the OMCM's input) is a rainbow colormap with symmetric normalisation:
  0 -> the colormap's middle, +vmax -> red, -vmax -> blue/violet (Dissertation Sec. 7.1.3).
  One rule for training and inference, `psi_to_condition_rgb`: every ψ image is normalised by its own
  max |ψ| (the dataset reader's per-frame images, the sketch->ψ pipeline's output). A generated ψ has no
  trustworthy absolute scale, so only the pattern is the condition.
"""

from __future__ import annotations

import numpy as np


def rainbow(x: np.ndarray) -> np.ndarray:
    """Matplotlib's `rainbow` colormap in closed form: x in [0, 1] -> RGB in [0, 1], shape (..., 3)."""
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    r = np.clip(np.abs(2.0 * x - 0.5), 0.0, 1.0)
    g = np.sin(np.pi * x)
    b = np.cos(0.5 * np.pi * x)
    return np.stack([r, g, b], axis=-1).astype(np.float32)


def psi_scale(psi: np.ndarray) -> float:
    """Symmetric normalisation constant: max |psi| (1.0 for an all-zero field)."""
    vmax = float(np.max(np.abs(psi))) if np.size(psi) else 0.0
    return vmax if vmax > 0.0 and np.isfinite(vmax) else 1.0


def psi_to_rgb(psi: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """Colour a stream function (..., H, W) as uint8 RGB (..., H, W, 3); red = positive, blue = negative.

    `vmax` fixes the normalisation (e.g. one value for a whole clip so colours are comparable
    across frames); by default it is max |psi| of the input.
    """
    psi = np.asarray(psi, dtype=np.float32)
    if not np.all(np.isfinite(psi)):
        raise ValueError("psi_to_rgb: expected a finite stream function, got NaN or Inf values")
    vmax = psi_scale(psi) if vmax is None else float(vmax)
    if not vmax > 0.0:
        raise ValueError(f"psi_to_rgb: expected vmax > 0, got {vmax}")
    rgb = rainbow(0.5 + 0.5 * psi / vmax)
    return np.round(rgb * 255.0).astype(np.uint8)


def psi_to_condition_rgb(psi: np.ndarray) -> np.ndarray:
    """The OMCM's ψ image: each (H, W) field of `psi` (..., H, W) coloured by its own max |ψ|; uint8 (..., H, W, 3).

    The one normalisation rule shared by the dataset reader (training) and the pipelines (inference). An all-zero
    field maps to the colormap's middle.
    """
    psi = np.asarray(psi, dtype=np.float32)
    if psi.ndim < 2:
        raise ValueError(f"psi_to_condition_rgb: expected (..., H, W), got shape {psi.shape}")
    if not np.all(np.isfinite(psi)):
        raise ValueError("psi_to_condition_rgb: expected a finite stream function, got NaN or Inf values")
    vmax = np.max(np.abs(psi), axis=(-2, -1), keepdims=True) if psi.size else np.ones(psi.shape[:-2] + (1, 1))
    vmax = np.where(vmax > 0.0, vmax, 1.0).astype(np.float32)
    rgb = rainbow(0.5 + 0.5 * psi / vmax)
    return np.round(rgb * 255.0).astype(np.uint8)


def image_flow_from_psi(psi: np.ndarray) -> np.ndarray:
    """Velocity implied by an image-layout psi (..., H, W), as image-space flow (..., H, W, 2) = (dx, drow).

    With y up: u = dpsi/dy, v = -dpsi/dx. Rows grow downward, so dpsi/dy = -dpsi/drow and the
    downward component is -v: flow = (u, -v) = (-dpsi/drow, dpsi/dcol), central differences
    (one-sided at the border), in cells per unit time.
    """
    psi = np.asarray(psi, dtype=np.float64)
    if psi.ndim < 2:
        raise ValueError(f"image_flow_from_psi: expected (..., H, W), got shape {psi.shape}")
    d_row = np.gradient(psi, axis=-2)
    d_col = np.gradient(psi, axis=-1)
    return np.stack([-d_row, d_col], axis=-1).astype(np.float32)
