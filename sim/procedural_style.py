"""Procedural styles of our own renders: named looks with an exact answer for any frame (the style LoRAs' data).

Dissertation Sec. 6.2 trains a style LoRA on a few stylised smoke images. We may ship no one else's art, so each
style here is a deterministic image function (OpenCV, `opencv-contrib` is a dependency) applied to our own
renders: a style LoRA learns it from a handful of train frames (`train/train_style_lora.py --procedural_style`),
and because `style(frame)` is known for every frame, how well the LoRA restyles a test frame is measured exactly
(`benchmarks/bench_style.py`).

- `inkwash`: a posterised ink wash. The smoke's density (its RGB distance from the frame's own fitted background,
  `video_guide.estimate_background`, as the physics guide reads it) softened a little (the wash) and posterised to
  four ink levels, blue-black ink on white paper.
- `pencil`: a coloured-pencil drawing of the smoke, `cv2.pencilSketch`'s colour output (a domain-transform
  filter, then the image dodged by its own blurred negative: the smoke in its colours with dark outlines), on a
  reflected border so the frame's edges draw no strokes, laid on white paper where there is smoke (its ink density,
  as `inkwash` reads it, ramped from `PENCIL_MASK_LOW` over `PENCIL_MASK_RAMP`). The drawing is of the smoke, not of
  the background: unmasked, the dodge drew the background's edge around every plume as a halo of its colour, and
  the drawing's smoke mask agreed with the frame's on 0.68 of it (0.88 masked, 20 test first frames).

Every style maps (H, W, 3) float32 RGB in [0, 1] (image layout) to the same, and is deterministic. The paper is a
white the frame autoencoder reproduces (a warmer paper came back nearly white from its round trip: 19.9 dB).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from smoke_video.sim.video_guide import background_distance


PAPER = np.array([0.95, 0.95, 0.94], np.float32)  # the white of the paper
INK = np.array([0.07, 0.08, 0.13], np.float32)  # blue-black ink
INK_LEVELS = 4  # posterised wash levels
INK_MAX = 0.92  # the darkest level's ink opacity
DENSITY_GAIN = 2.0  # RGB distance from the background (in [0, sqrt 3]) / sqrt 3 x this = ink density, clipped to 1
WASH_SIGMA = 0.6  # px: the wash's softening before posterising
PENCIL_BORDER = 16  # px of reflected border around the frame while drawing
PENCIL = {"sigma_s": 10.0, "sigma_r": 0.08, "shade_factor": 0.03}  # cv2.pencilSketch's settings at 64 x 64
PENCIL_MASK_LOW = 0.05  # ink density below which the pencil leaves the paper bare
PENCIL_MASK_RAMP = 0.2  # ink density over which the drawing fades in above that


@dataclass(frozen=True)
class ProceduralStyle:
    """A named look: the image function, its LoRA's trigger word and the caption its training images get."""

    name: str
    trigger: str
    description: str  # how the look is made, for the model card
    function: Callable[[np.ndarray], np.ndarray]

    @property
    def caption(self) -> str:
        """The caption of its training images and the prompt of its style step: the trigger word first."""
        return f"{self.trigger} style, {self.description.split(':')[0]}"

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return apply_style(self.function, rgb)


def _check_frame(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"procedural style: expected an (H, W, 3) RGB frame, got shape {rgb.shape}")
    if not np.issubdtype(rgb.dtype, np.floating) or not np.isfinite(rgb).all():
        raise ValueError(f"procedural style: expected finite float RGB in [0, 1], got dtype {rgb.dtype}")
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def apply_style(function: Callable[[np.ndarray], np.ndarray], rgb: np.ndarray) -> np.ndarray:
    """`function(rgb)` on a checked frame, back as float32 in [0, 1]."""
    return np.clip(function(_check_frame(rgb)), 0.0, 1.0).astype(np.float32)


def ink_density(rgb: np.ndarray) -> np.ndarray:
    """(H, W) in [0, 1]: the smoke's RGB distance from the frame's fitted background, scaled and clipped."""
    return np.clip(background_distance(rgb) / np.sqrt(3.0) * DENSITY_GAIN, 0.0, 1.0)


def inkwash(rgb: np.ndarray) -> np.ndarray:
    """The posterised ink wash of a frame."""
    density = cv2.GaussianBlur(ink_density(rgb).astype(np.float32), (0, 0), WASH_SIGMA)
    opacity = np.floor(density * INK_LEVELS + 0.5).clip(0, INK_LEVELS) / INK_LEVELS * INK_MAX
    return PAPER * (1.0 - opacity[..., None]) + INK * opacity[..., None]


def pencil(rgb: np.ndarray) -> np.ndarray:
    """The coloured-pencil drawing of a frame's smoke (cv2.pencilSketch's colour output) on white paper."""
    bgr = np.round(rgb[..., ::-1] * 255.0).astype(np.uint8)
    pad = PENCIL_BORDER
    padded = cv2.copyMakeBorder(bgr, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    _, colour = cv2.pencilSketch(padded, **PENCIL)
    drawing = colour[pad:-pad, pad:-pad, ::-1].astype(np.float32) / 255.0
    cover = np.clip((ink_density(rgb) - PENCIL_MASK_LOW) / PENCIL_MASK_RAMP, 0.0, 1.0)[..., None]
    return PAPER * (1.0 - cover) + drawing * cover


STYLES: dict[str, ProceduralStyle] = {
    style.name: style
    for style in (
        ProceduralStyle(
            "inkwash",
            "inkwash",
            "ink wash painting of smoke: the smoke's density posterised to four levels of blue-black ink on white "
            "paper, softened a little first",
            inkwash,
        ),
        ProceduralStyle(
            "pencil",
            "pencilart",
            "coloured pencil drawing of smoke: cv2.pencilSketch's colour output laid on white paper where there "
            "is smoke (the smoke in its colours with dark outlines)",
            pencil,
        ),
    )
}


def get_style(name: str) -> ProceduralStyle:
    """The procedural style of that name; a clear error naming the known ones otherwise."""
    if name not in STYLES:
        raise ValueError(f"procedural style: expected one of {sorted(STYLES)}, got {name!r}")
    return STYLES[name]
