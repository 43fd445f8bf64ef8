"""Writing images as PNG, atomically: float in [0, 1] or uint8, gray (H, W) or RGB (H, W, 3)."""

from __future__ import annotations

import os

import cv2
import numpy as np

from smoke_video.atomic import atomic_path


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Float in [0, 1] (clipped) -> uint8 in [0, 255]; uint8 passes through."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return image
    return np.round(np.clip(image.astype(np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write a gray (H, W) or RGB (H, W, 3) image (float in [0, 1] or uint8) to `path` as PNG."""
    image = to_uint8(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[-1] != 3):
        raise ValueError(f"write_png: expected an image (H, W) or (H, W, 3), got shape {image.shape}")
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image[..., ::-1] if image.ndim == 3 else image):
            raise OSError(f"write_png: could not write {os.fspath(path)}")
