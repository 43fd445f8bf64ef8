"""How well one stream function matches another: Pearson correlation and whole-field velocity cosine.

Both are pure functions on image-layout fields (..., H, W) and compare sample by sample (the leading axes are a
batch). The velocity is the project's one ψ -> velocity operator, `smoke_video.psi_image.image_flow_from_psi`
(u = ∂ψ/∂y, v = -∂ψ/∂x with y up). Both scores ignore ψ's overall scale and offset (a ψ + b with a > 0 scores as
ψ), so a generator is not charged for the per-frame normalisation of its training data.
"""

from __future__ import annotations

import numpy as np

from smoke_video.psi_image import image_flow_from_psi


def _check_pair(a: np.ndarray, b: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(f"{name}: expected two fields of one shape (..., H, W), got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError(f"{name}: expected finite fields, got NaN or inf")
    return a, b


def pearson(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pearson correlation of two fields over their last two axes (..., H, W) -> (...); 0 where either is constant."""
    a, b = _check_pair(a, b, "pearson")
    a = a - a.mean(axis=(-2, -1), keepdims=True)
    b = b - b.mean(axis=(-2, -1), keepdims=True)
    denominator = np.sqrt(np.sum(a * a, axis=(-2, -1)) * np.sum(b * b, axis=(-2, -1)))
    numerator = np.sum(a * b, axis=(-2, -1))
    return np.where(denominator > 0, numerator / np.where(denominator > 0, denominator, 1.0), 0.0)


def velocity_cosine(psi_a: np.ndarray, psi_b: np.ndarray) -> np.ndarray:
    """Whole-field cosine Σ f_a·f_b / (‖f_a‖ ‖f_b‖) of the velocities two ψ imply, (..., H, W) -> (...).

    Sums run over every pixel and both components (one vector per field, not a mean of per-pixel cosines), so
    fast regions weigh more; 0 where either field is at rest.
    """
    psi_a, psi_b = _check_pair(psi_a, psi_b, "velocity_cosine")
    f_a = image_flow_from_psi(psi_a).astype(np.float64)  # (..., H, W, 2)
    f_b = image_flow_from_psi(psi_b).astype(np.float64)
    axes = (-3, -2, -1)
    denominator = np.sqrt(np.sum(f_a * f_a, axis=axes) * np.sum(f_b * f_b, axis=axes))
    numerator = np.sum(f_a * f_b, axis=axes)
    return np.where(denominator > 0, numerator / np.where(denominator > 0, denominator, 1.0), 0.0)
