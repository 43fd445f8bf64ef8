"""Does a smoke frame show the smoke colour and background its prompt names? A classifier into the render vocabulary.

The vocabulary is the renderer's (`smoke_video.sim.render`: `SMOKE_COLOURS`, `BACKGROUNDS`), the words the prompt
uses (`smoke_video.sim.prompt.make_prompt`). A frame is explained with the render model run backwards: every pixel
is the Beer-Lambert blend bg + alpha (c - bg) of a named background bg (a top-to-bottom gradient) and a named smoke
colour c, alpha the least-squares opacity clipped to [0, 1].

- background: the one whose best blend (over the colours) leaves the smallest mean residual over all pixels, plus
  `BACKGROUND_MATCH_WEIGHT` x the fraction of pixels farther than `BACKGROUND_MATCH_TOLERANCE` from it. The blend
  makes smoke covering most of the frame harmless; the second term settles the mirror cases a blend explains both
  ways (white smoke on black = black smoke on white for every grey in between) in favour of the background that
  most pixels show exactly.
- smoke colour: over the most opaque pixels (the `SMOKE_TOP_FRACTION` farthest from the background), the colour
  with the smallest mean blend residual plus `OPACITY_WEIGHT` x mean (1 - alpha): the most opaque smoke shows its
  own colour, which settles colours on one line through the background (white and grey on black) unless the smoke
  is thinner than the darker colour. Frames where no pixel is `MIN_SMOKE_CONTRAST` from the background show no
  smoke: colour None.

Measured on renders (tests): exact on localised smoke of every background x contrasting colour x gain; errors
appear when smoke covers the whole frame, and thin white smoke (peak alpha < 0.6) on a dark background reads grey.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoke_video.image_range import to_unit_range
from smoke_video.sim.render import BACKGROUNDS, SMOKE_COLOURS


BACKGROUND_MATCH_TOLERANCE = 0.05  # RGB distance (in [0, 1] units) within which a pixel shows the background
BACKGROUND_MATCH_WEIGHT = 0.1  # weight of the fraction of pixels that do not show the background exactly
SMOKE_TOP_FRACTION = 0.05  # the most opaque fraction of the pixels decides the smoke colour
OPACITY_WEIGHT = 0.1  # weight of the mean transparency (1 - alpha) of those pixels
MIN_SMOKE_CONTRAST = 0.1  # RGB distance (in [0, 1] units) below which a frame shows no smoke


@dataclass(frozen=True)
class FrameColours:
    """What a frame shows, in the prompt's words; `smoke_colour` is None when no smoke is visible."""

    background: str
    smoke_colour: str | None


def prompt_colours(prompt: str) -> FrameColours:
    """The smoke colour ('<colour> smoke') and background ('<background> background') a prompt names.

    The longest matching background wins ('dark blue to black background' also ends in 'black background').
    """
    colours = [c for c in SMOKE_COLOURS if f"{c} smoke" in prompt]
    backgrounds = sorted((b for b in BACKGROUNDS if f"{b} background" in prompt), key=len, reverse=True)
    if len(colours) != 1 or not backgrounds:
        raise ValueError(
            f"prompt_colours: expected a prompt naming one '<colour> smoke' of {sorted(SMOKE_COLOURS)} and a "
            f"'<background> background' of {sorted(BACKGROUNDS)}, got {prompt!r}"
        )
    return FrameColours(background=backgrounds[0], smoke_colour=colours[0])


def background_images(height: int, width: int) -> dict[str, np.ndarray]:
    """Every named background as float32 RGB (H, W, 3) in [0, 1] (the renderer's vertical gradient)."""
    t = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]  # (H, 1, 1), row 0 = top
    out = {}
    for name, (top, bottom) in BACKGROUNDS.items():
        column = (1.0 - t) * np.asarray(top, np.float32) + t * np.asarray(bottom, np.float32)  # (H, 1, 3)
        out[name] = np.broadcast_to(column, (height, width, 3))
    return out


def _as_unit_rgb(frame: np.ndarray) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[-1] != 3:
        raise ValueError(f"classify_frame: expected an RGB frame (H, W, 3), got shape {frame.shape}")
    return to_unit_range(frame, "classify_frame")


def blend_fit(rgb: np.ndarray, background: np.ndarray, colour: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residual |rgb - bg - alpha (c - bg)| and opacity alpha (least squares, clipped to [0, 1]) per pixel (..., 3)."""
    deviation = rgb - background
    direction = colour - background  # the blend's line per pixel (the background may be a gradient)
    norm2 = np.sum(direction * direction, axis=-1)
    alpha = np.clip(np.sum(deviation * direction, axis=-1) / np.maximum(norm2, 1e-12), 0.0, 1.0)
    return np.linalg.norm(deviation - alpha[..., None] * direction, axis=-1), alpha


def _colours() -> dict[str, np.ndarray]:
    return {name: np.asarray(rgb, np.float64) for name, rgb in SMOKE_COLOURS.items()}


def classify_background(frame: np.ndarray) -> str:
    """The named background that, blended with its best smoke colour, explains the frame best (see the module doc)."""
    rgb = _as_unit_rgb(frame).astype(np.float64)
    scores = {}
    for name, bg in background_images(*rgb.shape[:2]).items():
        bg = bg.astype(np.float64)
        residual = min(float(blend_fit(rgb, bg, c)[0].mean()) for c in _colours().values())
        off = float(np.mean(np.linalg.norm(rgb - bg, axis=-1) > BACKGROUND_MATCH_TOLERANCE))
        scores[name] = residual + BACKGROUND_MATCH_WEIGHT * off
    return min(scores, key=scores.get)


def classify_smoke_colour(frame: np.ndarray, background: str) -> str | None:
    """The named smoke colour that best explains the most opaque pixels over `background` (None: no visible smoke)."""
    rgb = _as_unit_rgb(frame).astype(np.float64)
    bg = background_images(*rgb.shape[:2])[background].astype(np.float64)
    distance = np.linalg.norm(rgb - bg, axis=-1)  # (H, W)
    if float(distance.max()) < MIN_SMOKE_CONTRAST:
        return None
    top = distance >= max(float(np.quantile(distance, 1.0 - SMOKE_TOP_FRACTION)), MIN_SMOKE_CONTRAST)
    scores = {}
    for name, colour in _colours().items():
        residual, alpha = blend_fit(rgb[top], bg[top], colour)  # (N,) each
        scores[name] = float(residual.mean()) + OPACITY_WEIGHT * float(np.mean(1.0 - alpha))
    return min(scores, key=scores.get)


def classify_frame(frame: np.ndarray) -> FrameColours:
    """Background, then smoke colour over it, of one RGB frame (H, W, 3), uint8 or float in [0, 1]."""
    background = classify_background(frame)
    return FrameColours(background=background, smoke_colour=classify_smoke_colour(frame, background))


def colour_agreement(frames: list[np.ndarray], prompts: list[str]) -> dict[str, list[bool]]:
    """Per frame: does the classified background / smoke colour equal what its prompt names?"""
    if len(frames) != len(prompts):
        raise ValueError(f"colour_agreement: expected one prompt per frame, got {len(frames)} frames, {len(prompts)}")
    named = [prompt_colours(p) for p in prompts]
    seen = [classify_frame(f) for f in frames]
    return {
        "background": [s.background == n.background for s, n in zip(seen, named)],
        "smoke_colour": [s.smoke_colour == n.smoke_colour for s, n in zip(seen, named)],
    }


def chance_accuracy() -> dict[str, float]:
    """Accuracy of a uniform guess over the vocabulary: 1 / number of backgrounds, 1 / number of smoke colours."""
    return {"background": 1.0 / len(BACKGROUNDS), "smoke_colour": 1.0 / len(SMOKE_COLOURS)}
