"""The one rule for image values everywhere an image enters (sketches, first frames, ψ images, videos to evaluate).

uint8 is divided by 255, uint16 by 65535, bool is 0 / 1. Floats must be finite and in [0, 1] - diffusers'
output convention; values within `FLOAT_TOLERANCE` outside it (rounding in a decoder) are clipped. Floats
in [-1, 1] with values clearly below 0 are diffusers' model-input convention and are mapped by (x + 1) / 2.
Anything else is a ValueError naming the input, what was expected and the range that came in.
"""

from __future__ import annotations

from typing import Any

import numpy as np


FLOAT_TOLERANCE = 1e-3  # float images may overshoot [0, 1] by this much (clipped)


def to_unit_range(array: np.ndarray, name: str) -> np.ndarray:
    """An image array of any supported dtype -> float32 in [0, 1], same shape (module rule)."""
    array = np.asarray(array)
    if array.dtype == np.bool_:
        return array.astype(np.float32)
    if array.dtype == np.uint8:
        return array.astype(np.float32) / 255.0
    if array.dtype == np.uint16:
        return array.astype(np.float32) / 65535.0
    if not np.issubdtype(array.dtype, np.floating):
        raise ValueError(f"{name}: expected dtype uint8, uint16, bool or float, got {array.dtype}")
    array = array.astype(np.float32)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got NaN or Inf")
    if array.size == 0:
        return array
    low, high = float(array.min()), float(array.max())
    if high > 1.0 + FLOAT_TOLERANCE or low < -1.0 - FLOAT_TOLERANCE:
        raise ValueError(
            f"{name}: expected float values in [0, 1] (or diffusers' [-1, 1]), got range [{low:.4g}, {high:.4g}]"
        )
    if low < -FLOAT_TOLERANCE:  # clearly negative: the [-1, 1] convention
        array = (array + 1.0) / 2.0
    return np.clip(array, 0.0, 1.0)


def from_signed(x: Any) -> Any:
    """diffusers' model-input range [-1, 1] -> [0, 1]: (x + 1) / 2, for arrays and tensors alike (not clipped)."""
    return (x + 1.0) / 2.0


def to_signed(x: Any) -> Any:
    """[0, 1] -> diffusers' model-input range [-1, 1]: 2 x - 1, the inverse of `from_signed`."""
    return x * 2.0 - 1.0


def unit_rgb(x: Any) -> Any:
    """A tensor of [-1, 1] images (the dataset reader's and the autoencoders' convention) -> float32 in [0, 1],
    clamped (decoder overshoot)."""
    return from_signed(x.float()).clamp(0.0, 1.0)
