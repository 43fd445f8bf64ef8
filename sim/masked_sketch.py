"""Masked sketch: the streamline sketch occluded by the frame's smoke (Dissertation Sec. 7.1.2).

The smoke mask is the density thresholded and then dilated by a disc, so strokes survive
only where smoke is (or is just about to be); everywhere else the sketch is erased. This
is the first-frame generator's input: early frames show only the strokes the smoke has
reached.
"""

from __future__ import annotations

import cv2
import numpy as np


def dilation_radius(height: int, width: int, fraction: float) -> int:
    """Dilation disc radius in pixels: `fraction` of the shorter image side, rounded (0 = no dilation)."""
    return int(round(fraction * min(height, width)))


def smoke_mask(density: np.ndarray, threshold: float, radius: int) -> np.ndarray:
    """Where there is smoke: density > threshold, dilated by a disc of `radius` pixels; bool (H, W)."""
    density = np.asarray(density)
    if density.ndim != 2:
        raise ValueError(f"smoke_mask: expected density of shape (H, W), got {density.shape}")
    if radius < 0:
        raise ValueError(f"smoke_mask: expected radius >= 0, got {radius}")
    mask = (density > threshold).astype(np.uint8)
    if radius > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        mask = cv2.dilate(mask, kernel)
    return mask.astype(bool)


def masked_sketch(sketch: np.ndarray, density: np.ndarray, threshold: float = 0.05, radius: int = 2) -> np.ndarray:
    """Erase the sketch (uint8 (H, W), 255 = stroke) wherever the frame has no smoke; uint8 (H, W)."""
    sketch = np.asarray(sketch)
    if sketch.shape != np.shape(density):
        raise ValueError(
            f"masked_sketch: expected sketch and density of one shape, got {sketch.shape} and {np.shape(density)}"
        )
    if sketch.dtype != np.uint8:
        raise ValueError(f"masked_sketch: expected a uint8 sketch, got {sketch.dtype}")
    return np.where(smoke_mask(density, threshold, radius), sketch, np.uint8(0))
