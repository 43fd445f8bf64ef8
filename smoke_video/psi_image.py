"""Stream function <-> image conventions shared by the dataset, the pipelines and evaluation.

Conventions (see docs/conventions.md):
- Every field handed between sub-packages is an image-layout array: shape (..., H, W),
  row 0 is the *top* of the picture, column 0 the left. The simulator works y-up inside
  `smoke_video.sim` and flips at its boundary.
- psi is sampled at each pixel's top-left corner (the grid node at x = col, y_image = row) in
  physical units of (velocity x cells); in a y-up frame u = dpsi/dy, v = -dpsi/dx
  (Dissertation eq. 3.24). Row 0 is the top wall and column 0 the left wall (psi = 0 there);
  the bottom and right walls (also 0) are implied. `image_velocity_from_psi` is THE operator
  from psi to velocity: for the simulator's psi it returns the stored cell-centred velocity
  exactly (to round-off).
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


def psi_nodes(psi: np.ndarray) -> np.ndarray:
    """All grid nodes (..., H+1, W+1) of an image-layout psi (..., H, W): adds the zero bottom row and right column."""
    psi = np.asarray(psi)
    if psi.ndim < 2:
        raise ValueError(f"psi_nodes: expected (..., H, W), got shape {psi.shape}")
    pad = [(0, 0)] * (psi.ndim - 2) + [(0, 1), (0, 1)]
    return np.pad(psi, pad)


def image_velocity_from_psi(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centred velocity (u rightward, v upward), each (..., H, W), of an image-layout psi (..., H, W).

    psi[r, c] is the node at pixel (r, c)'s top-left corner (docs/conventions.md). On the MAC
    faces, u = dpsi/dy is the difference down a vertical face (y up = rows decreasing) and
    v = -dpsi/dx the difference along a horizontal face; each cell averages its two faces, as
    the simulator's stored velocity does (`sim.frame.frame_fields`), so this recovers it exactly.
    """
    n = psi_nodes(np.asarray(psi, dtype=np.float64))  # (..., H+1, W+1)
    u_faces = n[..., :-1, :] - n[..., 1:, :]  # (..., H, W+1): psi(top) - psi(bottom) of each vertical face
    v_faces = n[..., :, :-1] - n[..., :, 1:]  # (..., H+1, W): -(psi(right) - psi(left)) of each horizontal face
    u = 0.5 * (u_faces[..., :, :-1] + u_faces[..., :, 1:])
    v = 0.5 * (v_faces[..., :-1, :] + v_faces[..., 1:, :])
    return u, v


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

    (u, -v) of `image_velocity_from_psi` (rows grow downward, so the downward component is -v),
    in cells per unit time.
    """
    psi = np.asarray(psi)
    if psi.ndim < 2:
        raise ValueError(f"image_flow_from_psi: expected (..., H, W), got shape {psi.shape}")
    u, v = image_velocity_from_psi(psi)
    return np.stack([u, -v], axis=-1).astype(np.float32)
