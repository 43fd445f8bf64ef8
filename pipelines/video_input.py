"""Normalise the video pipeline's image inputs (first frame, ψ colour maps) to float RGB tensors in [0, 1].

Rules (applied by `rgb_to_tensor`):

* PIL images are converted to RGB. A list of PIL images is a frame sequence.
* NumPy arrays are channel-last (the layout of `smoke_video.psi_image.psi_to_rgb`): `(H, W)` gray, `(H, W, 3)`,
  `(F, H, W, 3)` frames, `(B, F, H, W, 3)` batches of frame sequences.
* torch tensors are channel-first: `(3, H, W)`, `(B, 3, H, W)`, `(B, 3, F, H, W)`.
* Values follow the one rule of `smoke_video.image_range` (uint8 / 255, uint16 / 65535, bool 0/1, floats finite in
  [0, 1], or diffusers' [-1, 1] mapped to [0, 1]).

Every violation raises `ValueError` naming the argument, what was expected and what came in.
"""

from __future__ import annotations

import numpy as np
import PIL.Image
import torch
import torch.nn.functional as F

from smoke_video.image_range import to_unit_range


def _to_unit_range(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """The values rule of `smoke_video.image_range`, on a CPU tensor (float16/bfloat16 read as float32)."""
    return torch.from_numpy(to_unit_range((tensor.float() if tensor.is_floating_point() else tensor).numpy(), name))


def rgb_to_tensor(value: object, name: str, sequence_axis: str = "frames") -> torch.Tensor:
    """PIL / list of PIL / channel-last array / channel-first tensor -> float channel-first tensor in [0, 1].

    Returns `(3, H, W)` for one image; a list of PIL images or an `(N, H, W, 3)` array becomes `(3, N, H, W)`
    frames when `sequence_axis == "frames"` (ψ colour maps) and `(N, 3, H, W)` images when it is `"batch"`
    (first frames); tensors keep their channel-first layout; `(B, F, H, W, 3)` arrays become `(B, 3, F, H, W)`.
    """
    if sequence_axis not in ("frames", "batch"):
        raise ValueError(f"sequence_axis: expected 'frames' or 'batch', got {sequence_axis!r}")
    if isinstance(value, PIL.Image.Image):
        value = np.asarray(value.convert("RGB"))
    elif isinstance(value, (list, tuple)) and value and all(isinstance(v, PIL.Image.Image) for v in value):
        value = np.stack([np.asarray(v.convert("RGB")) for v in value])  # (F, H, W, 3)
    if isinstance(value, np.ndarray):
        if value.ndim == 2:
            value = np.repeat(value[..., None], 3, axis=-1)  # gray (H, W) -> (H, W, 3)
        if value.ndim not in (3, 4, 5) or value.shape[-1] != 3:
            raise ValueError(
                f"{name}: expected a channel-last array (H, W, 3), (F, H, W, 3) or (B, F, H, W, 3), "
                f"got shape {value.shape}"
            )
        tensor = torch.from_numpy(np.array(value))  # a writable copy
        if tensor.ndim == 3 or (tensor.ndim == 4 and sequence_axis == "frames"):
            tensor = tensor.movedim(-1, 0)  # (3, H, W) or (3, F, H, W)
        else:
            tensor = tensor.movedim(-1, 1)  # (B, 3, H, W) or (B, 3, F, H, W)
        return _to_unit_range(tensor, name)
    if isinstance(value, torch.Tensor):
        channel_axis = 0 if value.ndim == 3 else 1
        if value.ndim not in (3, 4, 5) or value.shape[channel_axis] != 3:
            raise ValueError(
                f"{name}: expected a channel-first tensor (3, H, W), (B, 3, H, W) or (B, 3, F, H, W), "
                f"got shape {tuple(value.shape)}"
            )
        return _to_unit_range(value.detach().cpu(), name)
    raise ValueError(
        f"{name}: expected a PIL image, a list of PIL images, a NumPy array or a torch tensor, got {type(value).__name__}"
    )


def resize_images(images: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Bilinear (antialiased) resize of the last two axes of `(N, C, H, W)` or `(N, C, F, H, W)` images."""
    if tuple(images.shape[-2:]) == (height, width):
        return images
    lead = images.shape[:-2]
    flat = images.reshape(-1, 1, *images.shape[-2:])  # (N * C [* F], 1, H, W)
    flat = F.interpolate(flat, size=(height, width), mode="bilinear", antialias=True, align_corners=False)
    return flat.reshape(*lead, height, width).clamp(0.0, 1.0)
