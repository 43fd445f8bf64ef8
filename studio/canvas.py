"""The drawing canvas: sketch and erase mask from a Gradio ImageEditor value, and uploaded sketches, checked.

The editor has two layers: `SKETCH_LAYER` holds the strokes (drawn over the background: a blank canvas or an
uploaded sketch), `MASK_LAYER` the painted erase mask (any colour: only where it is painted counts). The
results follow `smoke_video.pipelines.sketch_input`'s rules, so the pipeline reads them as it reads files.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import PIL.Image
import torch

from smoke_video.pipelines.sketch_input import letterbox, normalize_sketch
from smoke_video.studio.errors import StudioInputError


SKETCH_LAYER, MASK_LAYER = "sketch", "erase mask"  # the editor's layers, in this order
MAX_UPLOAD_BYTES = 20 * 2**20  # a sketch is a line drawing: 20 MiB is generous
MAX_UPLOAD_PIXELS = 4096 * 4096
EMPTY_CANVAS = "The canvas is empty: draw a few streamlines (or upload a sketch) first."


def _rgba(image: np.ndarray, name: str) -> np.ndarray:
    """An editor image (H, W), (H, W, 3) or (H, W, 4) uint8 -> (H, W, 4) uint8."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise StudioInputError(f"{name}: expected a uint8 image (H, W[, C]), got {image.dtype} {image.shape}")
    if image.ndim == 2:
        image = image[..., None]
    channels = image.shape[-1]
    if channels == 1:
        image = np.repeat(image, 3, axis=-1)
    elif channels not in (3, 4):
        raise StudioInputError(f"{name}: expected 1, 3 or 4 channels, got {channels}")
    if image.shape[-1] == 3:
        image = np.concatenate([image, np.full(image.shape[:2] + (1,), 255, np.uint8)], axis=-1)
    return image


def _fit(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of an (h, w, C) image to (height, width) (layers of another size than the base)."""
    if image.shape[:2] == (height, width):
        return image
    rows = (np.arange(height) * image.shape[0] // height).clip(0, image.shape[0] - 1)
    cols = (np.arange(width) * image.shape[1] // width).clip(0, image.shape[1] - 1)
    return image[rows][:, cols]


def _over(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """Porter-Duff "over" of two (H, W, 4) uint8 images."""
    t, b = top.astype(np.float32) / 255.0, bottom.astype(np.float32) / 255.0
    ta, ba = t[..., 3:], b[..., 3:]
    alpha = ta + ba * (1.0 - ta)
    rgb = (t[..., :3] * ta + b[..., :3] * ba * (1.0 - ta)) / np.maximum(alpha, 1e-6)
    return np.round(np.concatenate([rgb, alpha], axis=-1) * 255.0).astype(np.uint8)


def has_strokes(sketch: np.ndarray) -> bool:
    """Whether a sketch image (H, W[, C]) uint8 has a stroke by the pipeline's rules (not an empty sketch)."""
    try:
        normalize_sketch(_rgba(sketch, "sketch").astype(np.float32) / 255.0)
    except ValueError:
        return False
    return True


def sketch_from_editor(value: dict | None) -> tuple[np.ndarray, np.ndarray | None]:
    """ImageEditor value -> (sketch (H, W, 4) uint8 RGBA, erase mask (H, W) uint8 255 = erase, or None).

    `value` is Gradio's {"background", "layers", "composite"} with numpy images (type="numpy"). The sketch is
    the strokes layer over the background; the mask is where the mask layer is painted (alpha >= 0.5), None
    if nothing is. An empty canvas raises `StudioInputError(EMPTY_CANVAS)`.
    """
    if value is None:
        raise StudioInputError(EMPTY_CANVAS)
    if not isinstance(value, dict):
        raise StudioInputError(f"sketch: expected the editor's value (a dict), got {type(value).__name__}")
    background = value.get("background")
    layers = [layer for layer in (value.get("layers") or []) if layer is not None]
    if background is None and not layers:
        raise StudioInputError(EMPTY_CANVAS)
    base = _rgba(layers[0] if background is None else background, "background")
    height, width = base.shape[:2]
    if background is None:
        base = np.zeros_like(base)  # transparent: the sketch rules read it as background
    sketch = _over(_fit(_rgba(layers[0], SKETCH_LAYER), height, width), base) if layers else base
    if not has_strokes(sketch):
        raise StudioInputError(EMPTY_CANVAS)
    mask = None
    if len(layers) > 1:
        painted = _fit(_rgba(layers[1], MASK_LAYER), height, width)[..., 3] >= 128  # (H, W)
        mask = painted.astype(np.uint8) * 255 if painted.any() else None
    return sketch, mask


def read_upload(path: str | os.PathLike, max_bytes: int = MAX_UPLOAD_BYTES, max_pixels: int = MAX_UPLOAD_PIXELS):
    """An uploaded file -> its PIL image (loaded), or `StudioInputError` saying what was wrong with it."""
    path = Path(path)
    name = path.name
    try:
        size = path.stat().st_size
    except OSError:
        raise StudioInputError(f"upload: expected an image file, got {name!r} (it cannot be read)") from None
    if size > max_bytes:
        raise StudioInputError(
            f"upload: expected an image file of at most {max_bytes / 2**20:.0f} MiB, got {name!r} of "
            f"{size / 2**20:.1f} MiB"
        )
    try:
        with PIL.Image.open(path) as image:
            width, height = image.size
            if width * height > max_pixels:
                raise StudioInputError(
                    f"upload: expected an image of at most {max_pixels / 1e6:.3g} megapixels, got {name!r} of "
                    f"{width}x{height} pixels"
                )
            image.load()
            return image.copy()
    except StudioInputError:
        raise
    except PIL.Image.DecompressionBombError:
        raise StudioInputError(
            f"upload: expected an image of at most {max_pixels / 1e6:.3g} megapixels, got {name!r} (far larger)"
        ) from None
    except (PIL.UnidentifiedImageError, OSError, ValueError, SyntaxError):  # SyntaxError: PIL's broken headers
        raise StudioInputError(
            f"upload: expected an image file (PNG, JPEG, WebP, BMP, ...), got {name!r}, which is not a readable image"
        ) from None


def sketch_for_canvas(path: str | os.PathLike, height: int, width: int) -> np.ndarray:
    """An uploaded sketch -> uint8 (height, width) black strokes on white, letterboxed: the editor's background.

    The upload is read by the pipeline's sketch rules (polarity, contrast; an empty one is refused) and
    max-pooled to the canvas, so what the canvas shows is what the pipeline will see.
    """
    image = read_upload(path)
    has_alpha = image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info)
    array = np.asarray(image.convert("RGBA" if has_alpha else "RGB"), dtype=np.float32) / 255.0
    try:
        strokes = normalize_sketch(array, name="upload")  # (h, w) strokes 1 on background 0
    except ValueError:
        raise StudioInputError(
            f"upload: expected a sketch with strokes, got {Path(path).name!r}, which is blank"
        ) from None
    fitted = letterbox(torch.from_numpy(strokes)[None, None], height, width)[0, 0].numpy()  # (H, W)
    return np.round((1.0 - fitted) * 255.0).astype(np.uint8)
