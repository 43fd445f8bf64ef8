"""Contact sheets: a grid of images (one row per sample, one column per stage or frame) as one uint8 RGB image.

Used by the training report, `make demo` and the comparison figure. Cells may be gray (H, W) or RGB (H, W, 3),
uint8 or float in [0, 1]; each is resized (nearest, so pixels stay visible) to the cell size.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

from smoke_video.atomic import atomic_path


def to_rgb_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8 / float in [0, 1] -> (H, W, 3) uint8."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[-1] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[-1] != 3):
        raise ValueError(f"contact sheet cell: expected (H, W) or (H, W, 3), got shape {image.shape}")
    if image.dtype != np.uint8:
        if not np.isfinite(image).all():
            raise ValueError("contact sheet cell: expected finite values, got NaN or Inf")
        image = np.round(np.clip(image.astype(np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.repeat(image[..., None], 3, axis=-1) if image.ndim == 2 else image


def contact_sheet(
    rows: Sequence[Sequence[np.ndarray]],
    column_labels: Sequence[str] | None = None,
    cell: int = 128,
    gap: int = 2,
) -> np.ndarray:
    """Grid image (H, W, 3) uint8: `rows[i][j]` at row i, column j, square cells of `cell` pixels, labels on top."""
    if not rows or not all(rows):
        raise ValueError("contact_sheet: expected at least one non-empty row, got none")
    n_cols = max(len(r) for r in rows)
    label_h = 14 if column_labels else 0
    height = label_h + len(rows) * (cell + gap) + gap
    width = n_cols * (cell + gap) + gap
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for j, label in enumerate(column_labels or []):
        draw.text((gap + j * (cell + gap) + 2, 1), str(label)[: cell // 6], fill=(0, 0, 0))
    for i, row in enumerate(rows):
        for j, image in enumerate(row):
            tile = Image.fromarray(to_rgb_u8(image)).resize((cell, cell), Image.NEAREST)
            sheet.paste(tile, (gap + j * (cell + gap), label_h + gap + i * (cell + gap)))
    return np.asarray(sheet)


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3) image atomically as PNG."""
    with atomic_path(path) as tmp:
        Image.fromarray(to_rgb_u8(image)).save(tmp, format="PNG")
