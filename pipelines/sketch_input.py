"""Turn whatever a user calls a sketch into the training convention: (B, 1, H, W) float, strokes 1, background 0.

The dataset stores sketches as uint8 images, 255 = stroke, 0 = background (white on black).
`load_sketch` accepts a path, a PIL image, a NumPy array or a torch tensor (or a list of them)
and applies these rules, in order, to each image:

1. Type and layout. Paths are opened with PIL: a directory, an empty, truncated or non-image file,
   or one over `MAX_IMAGE_PIXELS` (a decompression bomb) is an error naming the file; float ("F")
   images follow the values rule below, 16-bit gray is divided by 65535. NumPy arrays are (H, W), (H, W, C) or
   (B, H, W, C); tensors are (H, W), (C, H, W) or (B, C, H, W); C is 1 (gray), 3 (RGB) or
   4 (RGBA); a rank-3 array whose last axis is not a channel count is read channels-first.
   Values follow the one rule of `smoke_video.image_range` (uint8 / 255, uint16 / 65535, bool 0/1,
   floats finite in [0, 1], or diffusers' [-1, 1] mapped to [0, 1]).
2. Colour -> gray: luma 0.299 R + 0.587 G + 0.114 B.
3. Alpha: transparent pixels are background. The image is composited onto white when its
   opaque pixels are mostly dark (dark ink), onto black otherwise.
4. Polarity: the background level is the median of the one-pixel border; if the border is
   ambiguous (median within 0.1 of mid-gray) the median of the whole image decides (strokes
   are the minority). A light background means black-on-white: the image is inverted.
5. Contrast: (g - background) / (max - background), clipped to [0, 1]. A sketch whose
   strokes differ from the background by less than `MIN_STROKE_CONTRAST` is empty: error.
6. Size: letterboxed to the pipeline's (height, width) - scaled to fit while keeping the
   aspect ratio, centred, padded with background. Downsampling takes the maximum over each
   output pixel's area (adaptive max pooling), so thin strokes survive; upsampling is bilinear.

Erase masks (`load_mask`) follow rules 1-3 (transparent = keep) and 6, with no polarity
guess: white / 1 = erase; the result is binarised at 0.5.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence

import numpy as np
import PIL.Image
import torch
import torch.nn.functional as F

from smoke_video.image_range import to_unit_range


SketchInput = str | os.PathLike | PIL.Image.Image | np.ndarray | torch.Tensor

# Smallest stroke/background difference (in [0, 1]) that counts as a stroke.
MIN_STROKE_CONTRAST = 8.0 / 255.0
MAX_IMAGE_PIXELS = 8192 * 8192  # larger files are refused before decoding (decompression bombs)
_LUMA = (0.299, 0.587, 0.114)


def _pil_to_array(image: PIL.Image.Image, name: str) -> np.ndarray:
    """PIL image -> float32 (H, W, C) in [0, 1], C in {1, 3, 4}; float and 16-bit modes keep their values."""
    width, height = image.size
    if width * height > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"{name}: expected an image of at most {MAX_IMAGE_PIXELS:,} pixels, got {width}x{height} "
            "(a decompression bomb, or far larger than any pipeline size)"
        )
    if image.mode == "F":  # 32-bit float: the image-values rule (finite, [0, 1] or [-1, 1]), not a clip to 0/1
        return to_unit_range(np.asarray(image, dtype=np.float32), name)[..., None]
    if image.mode in ("I", "I;16", "I;16B", "I;16L"):  # 16-bit (or int32) gray
        values = np.asarray(image).astype(np.int64)
        high = int(values.max()) if values.size else 0
        if values.size and (int(values.min()) < 0 or high > 65535):
            raise ValueError(f"{name}: expected 16-bit gray values in [0, 65535], got [{int(values.min())}, {high}]")
        return (values.astype(np.float32) / (255.0 if high <= 255 else 65535.0))[..., None]
    has_alpha = image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info)
    if has_alpha:
        image = image.convert("RGBA")
    elif image.mode in ("1", "L"):
        image = image.convert("L")
    else:
        image = image.convert("RGB")
    array = np.asarray(image, dtype=np.float32) / 255.0
    return array[..., None] if array.ndim == 2 else array


def read_image_file(path: str | os.PathLike, name: str) -> np.ndarray:
    """An image file -> float32 (H, W, C) in [0, 1]; anything unreadable is a ValueError naming `name` and the file."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ValueError(f"{name}: expected an image file, got {path!r} (a directory)")
    if not os.path.isfile(path):
        raise ValueError(f"{name}: expected an existing image file, got {path!r} (not found)")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{name}: expected an image file, got {path!r} (an empty file)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", PIL.Image.DecompressionBombWarning)
            with PIL.Image.open(path) as image:
                array = _pil_to_array(image, name)
    except ValueError:
        raise
    except (PIL.Image.DecompressionBombError, PIL.Image.DecompressionBombWarning) as err:
        raise ValueError(
            f"{name}: expected an image of at most {MAX_IMAGE_PIXELS:,} pixels, got {path!r} ({err})"
        ) from None
    except PIL.UnidentifiedImageError:
        raise ValueError(
            f"{name}: expected an image file (PNG, JPEG, ...), got {path!r} (not an image PIL can read)"
        ) from None
    except (OSError, SyntaxError, EOFError) as err:  # truncated or corrupt data
        reason = " ".join(str(err).split()) or type(err).__name__
        raise ValueError(f"{name}: expected a readable image file, got {path!r} ({reason})") from None
    return array


def _split_images(sketch: object, name: str) -> list[np.ndarray]:
    """One user input -> a list of float32 (H, W, C) arrays in [0, 1] (rule 1)."""
    if isinstance(sketch, (str, os.PathLike)):
        return [read_image_file(sketch, name)]
    if isinstance(sketch, PIL.Image.Image):
        return [_pil_to_array(sketch, name)]
    if isinstance(sketch, torch.Tensor):
        array = to_unit_range((sketch.float() if sketch.is_floating_point() else sketch).detach().cpu().numpy(), name)
        if array.ndim == 2:
            return [array[..., None]]
        if array.ndim == 3:
            channels_first = array.shape[0] in (1, 3, 4) or array.shape[-1] not in (1, 3, 4)
            return [np.moveaxis(array, 0, -1) if channels_first else array]  # (H, W, C)
        if array.ndim == 4:
            return [np.moveaxis(a, 0, -1) for a in array]  # (B, C, H, W) -> B x (H, W, C)
        raise ValueError(
            f"{name}: expected a tensor (H, W), (C, H, W) or (B, C, H, W), got shape {tuple(sketch.shape)}"
        )
    if isinstance(sketch, np.ndarray):
        array = to_unit_range(sketch, name)
        if array.ndim == 2:
            return [array[..., None]]
        if array.ndim == 3:
            channels_last = array.shape[-1] in (1, 3, 4) or array.shape[0] not in (1, 3, 4)
            return [array if channels_last else np.moveaxis(array, 0, -1)]  # (H, W, C)
        if array.ndim == 4:
            return list(array)  # (B, H, W, C) -> B x (H, W, C)
        raise ValueError(f"{name}: expected an array (H, W), (H, W, C) or (B, H, W, C), got shape {sketch.shape}")
    raise ValueError(
        f"{name}: expected a path, PIL image, NumPy array or torch tensor (or a list of them), got {type(sketch).__name__}"
    )


def _gray_and_alpha(image: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(H, W, C) -> gray (H, W) and alpha (H, W) or None (rule 2)."""
    channels = image.shape[-1]
    if channels not in (1, 3, 4):
        raise ValueError(f"{name}: expected 1, 3 or 4 channels (gray, RGB, RGBA), got {channels}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise ValueError(f"{name}: expected an image at least 2x2 pixels, got {image.shape[0]}x{image.shape[1]}")
    gray = image[..., 0] if channels == 1 else image[..., :3] @ np.asarray(_LUMA, dtype=np.float32)
    alpha = image[..., 3] if channels == 4 and float(image[..., 3].min()) < 1.0 else None
    return gray.astype(np.float32), alpha


def _border(gray: np.ndarray) -> np.ndarray:
    """The one-pixel frame of an (H, W) image, flattened."""
    return np.concatenate([gray[0], gray[-1], gray[1:-1, 0], gray[1:-1, -1]])


def normalize_sketch(image: np.ndarray, name: str = "sketch") -> np.ndarray:
    """One float (H, W, C) image in [0, 1] -> (H, W) strokes 1 on background 0 (rules 2-5)."""
    gray, alpha = _gray_and_alpha(image, name)
    if alpha is not None:
        opaque = gray[alpha > 0.5]
        ink_is_dark = opaque.size > 0 and float(np.median(opaque)) < 0.5
        gray = alpha * gray + (1.0 - alpha) * (1.0 if ink_is_dark else 0.0)
    background = float(np.median(_border(gray)))
    if abs(background - 0.5) < 0.1:
        background = float(np.median(gray))
    if background > 0.5:
        gray, background = 1.0 - gray, 1.0 - background
    contrast = float(gray.max()) - background
    if contrast < MIN_STROKE_CONTRAST:
        raise ValueError(
            f"{name}: expected at least one stroke differing from the background by >= {MIN_STROKE_CONTRAST:.3f}, "
            f"got an empty sketch (largest difference {max(contrast, 0.0):.3f})"
        )
    return np.clip((gray - background) / contrast, 0.0, 1.0)


def letterbox(image: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """(N, 1, h, w) -> (N, 1, height, width): fit keeping the aspect, centre, pad with 0 (rule 6)."""
    h, w = image.shape[-2:]
    scale = min(height / h, width / w)
    new_h, new_w = max(1, min(height, round(h * scale))), max(1, min(width, round(w * scale)))
    if new_h <= h and new_w <= w:
        resized = F.adaptive_max_pool2d(image, (new_h, new_w))
    else:
        resized = F.interpolate(image, size=(new_h, new_w), mode="bilinear", align_corners=False)
    top, left = (height - new_h) // 2, (width - new_w) // 2
    return F.pad(resized, (left, width - new_w - left, top, height - new_h - top), value=0.0)


def _as_list(inputs: object, name: str) -> list:
    if isinstance(inputs, (list, tuple)):
        if len(inputs) == 0:
            raise ValueError(f"{name}: expected at least one image, got an empty {type(inputs).__name__}")
        return list(inputs)
    return [inputs]


def _check_size(height: int, width: int, name: str) -> None:
    if not (isinstance(height, int) and isinstance(width, int) and height > 0 and width > 0):
        raise ValueError(f"{name}: expected positive integer height and width, got {height!r} x {width!r}")


def decode_images(inputs: SketchInput | Sequence[SketchInput], name: str = "sketch") -> list[np.ndarray]:
    """Any input (or list) -> one float32 (H, W, C) array in [0, 1] per image (rule 1): files are read once here."""
    return [array for item in _as_list(inputs, name) for array in _split_images(item, name)]


def sketch_tensor(images: Sequence[np.ndarray], height: int, width: int, name: str = "sketch") -> torch.Tensor:
    """Decoded images (`decode_images`) -> float32 (B, 1, height, width), strokes 1 on background 0 (rules 2-6)."""
    _check_size(height, width, name)
    tensors = []
    for i, array in enumerate(images):
        label = name if len(images) == 1 else f"{name}[{i}]"
        gray = torch.from_numpy(normalize_sketch(array, label))[None, None]  # (1, 1, h, w)
        tensors.append(letterbox(gray, height, width))
    return torch.cat(tensors)  # (B, 1, H, W)


def mask_tensor(images: Sequence[np.ndarray], height: int, width: int, name: str = "erase_mask") -> torch.Tensor:
    """Decoded erase masks -> float32 (B, 1, height, width) in {0, 1}, white / 1 = erase, transparent = keep."""
    _check_size(height, width, name)
    masks = []
    for array in images:
        gray, alpha = _gray_and_alpha(array, name)
        if alpha is not None:
            gray = alpha * gray
        masks.append(torch.from_numpy(gray)[None, None])  # (1, 1, h, w)
    return torch.cat([(letterbox(m, height, width) > 0.5).float() for m in masks])  # (B, 1, H, W)


def load_sketch(
    sketch: SketchInput | Sequence[SketchInput], height: int, width: int, name: str = "sketch"
) -> torch.Tensor:
    """Any sketch input (or list) -> float32 (B, 1, height, width), strokes 1 on background 0 (module rules 1-6)."""
    _check_size(height, width, name)
    return sketch_tensor(decode_images(sketch, name), height, width, name)


def load_mask(
    mask: SketchInput | Sequence[SketchInput], height: int, width: int, name: str = "erase_mask"
) -> torch.Tensor:
    """An erase mask (white / 1 = erase) -> float32 (B, 1, height, width) in {0, 1}; transparent = keep."""
    _check_size(height, width, name)
    return mask_tensor(decode_images(mask, name), height, width, name)
