"""Density -> RGB smoke frame over a background, with per-scene randomised look (Dissertation Sec. 7.1.1).

The smoke is composited with Beer-Lambert opacity, alpha = 1 - exp(-gain * density): thin
smoke is translucent, thick smoke saturates to the smoke colour. Colours carry names so that
the text prompt (`smoke_video.sim.prompt`) can describe exactly what the render shows. The
thickness word is drawn first and the gain is then fitted to the clip (`fit_gain`), so that the
render's measured opacity (`smoke_opacity`) is the word's target whatever the clip's densities.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# Smoke colours: name -> RGB in [0, 1]. Names are the words the prompt uses (all in smoke_video.text's vocabulary).
SMOKE_COLOURS: dict[str, tuple[float, float, float]] = {
    "white": (0.96, 0.96, 0.96),
    "grey": (0.60, 0.60, 0.62),
    "red": (0.90, 0.16, 0.12),
    "orange": (0.98, 0.55, 0.10),
    "yellow": (0.97, 0.88, 0.20),
    "green": (0.22, 0.80, 0.30),
    "blue": (0.20, 0.45, 0.95),
    "purple": (0.62, 0.28, 0.86),
    "pink": (0.98, 0.52, 0.75),
    "black": (0.05, 0.05, 0.06),
}

# Backgrounds: name -> (top RGB, bottom RGB); equal colours give a solid background.
BACKGROUNDS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "black": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "white": ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0)),
    "dark blue": ((0.03, 0.05, 0.22), (0.03, 0.05, 0.22)),
    "dark grey": ((0.16, 0.16, 0.17), (0.16, 0.16, 0.17)),
    "light blue": ((0.62, 0.80, 0.98), (0.62, 0.80, 0.98)),
    "dark blue to black": ((0.08, 0.12, 0.36), (0.0, 0.0, 0.0)),
}

# Thickness words -> target smoke opacity of the render (`smoke_opacity`); `fit_gain` hits the target.
THICKNESS_OPACITY: dict[str, float] = {"thin": 0.3, "soft": 0.55, "thick": 0.8}

# Minimum Euclidean RGB distance between smoke and (either end of) the background, so smoke stays visible.
MIN_CONTRAST = 0.45


@dataclass(frozen=True)
class RenderParams:
    """How one scene looks; drawn once per scene by `random_render_params`."""

    smoke_colour: str  # key of SMOKE_COLOURS
    background: str  # key of BACKGROUNDS
    gain: float  # opacity gain: alpha = 1 - exp(-gain * density); larger = thicker-looking smoke
    thickness: str = "soft"  # key of THICKNESS_OPACITY: the look `fit_gain` fits the gain to

    def __post_init__(self) -> None:
        for name, table in (
            ("thickness", THICKNESS_OPACITY),
            ("smoke_colour", SMOKE_COLOURS),
            ("background", BACKGROUNDS),
        ):
            if getattr(self, name) not in table:
                raise ValueError(f"{name}: expected one of {sorted(table)}, got {getattr(self, name)!r}")
        if not (np.isfinite(self.gain) and self.gain > 0.0):
            raise ValueError(f"gain: expected a finite value > 0, got {self.gain}")


def contrast(smoke_colour: str, background: str) -> float:
    """Smallest RGB distance between a smoke colour and the background's two ends."""
    s = np.asarray(SMOKE_COLOURS[smoke_colour])
    top, bottom = (np.asarray(c) for c in BACKGROUNDS[background])
    return float(min(np.linalg.norm(s - top), np.linalg.norm(s - bottom)))


def random_render_params(rng: np.random.Generator, gain_range: tuple[float, float] = (1.5, 8.0)) -> RenderParams:
    """Draw a background, a smoke colour that contrasts with it, a log-uniform opacity gain and a thickness word.

    The drawn gain is the look of a scene without a clip to fit to; a dataset scene replaces it
    by `fit_gain` for its thickness word.
    """
    background = str(rng.choice(sorted(BACKGROUNDS)))
    colours = [c for c in sorted(SMOKE_COLOURS) if contrast(c, background) >= MIN_CONTRAST]
    smoke = str(rng.choice(colours))
    lo, hi = gain_range
    gain = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    thickness = str(rng.choice(sorted(THICKNESS_OPACITY)))
    return RenderParams(smoke_colour=smoke, background=background, gain=round(gain, 4), thickness=thickness)


def smoke_opacity(alpha: np.ndarray) -> float:
    """How opaque the smoke looks where it is: the opacity-weighted mean opacity sum(a^2) / sum(a) (0 without smoke).

    Threshold-free and measurable on the render alone (alpha from the RGB, smoke colour and
    background); 1 = solid colour, small = translucent veils.
    """
    a = np.asarray(alpha, dtype=np.float64)
    total = float(a.sum())
    return float((a * a).sum()) / total if total > 0 else 0.0


def fit_gain(density: np.ndarray, target: float, max_values: int = 1 << 18) -> float:
    """The gain g with smoke_opacity(1 - exp(-g * density)) = target, by bisection on log g (density (..., H, W)).

    `density` may be a whole clip; it is subsampled (frames, then rows and columns) to at most
    about `max_values` values. Returns NaN when there is no smoke.
    """
    rho = np.maximum(np.asarray(density, dtype=np.float32), 0.0)
    rho = rho.reshape(-1, *rho.shape[-2:])  # (F, H, W)
    step_f = max(1, rho.shape[0] // 16)
    rho = rho[::step_f]
    step_xy = max(1, int(np.ceil(np.sqrt(rho.size / max_values))))
    rho = rho[:, ::step_xy, ::step_xy][rho[:, ::step_xy, ::step_xy] > 0].astype(np.float64)
    if rho.size == 0:
        return float("nan")
    lo, hi = np.log(1e-4), np.log(1e6)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if smoke_opacity(-np.expm1(-np.exp(mid) * rho)) < target:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


def background_image(params: RenderParams, height: int, width: int) -> np.ndarray:
    """Background as float32 RGB (H, W, 3) in [0, 1]: a vertical gradient from top to bottom colour."""
    top, bottom = (np.asarray(c, dtype=np.float32) for c in BACKGROUNDS[params.background])
    t = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]  # (H, 1, 1), row 0 = top
    column = (1.0 - t) * top + t * bottom  # (H, 1, 3)
    return np.broadcast_to(column, (height, width, 3))


def smoke_alpha(density: np.ndarray, gain: float) -> np.ndarray:
    """Beer-Lambert opacity 1 - exp(-gain * density) of an image-layout density (..., H, W), float32 in [0, 1)."""
    rho = np.maximum(np.asarray(density, dtype=np.float32), 0.0)
    return -np.expm1(-np.float32(gain) * rho)


def composite(alpha: np.ndarray, params: RenderParams, background: np.ndarray) -> np.ndarray:
    """Blend the smoke colour over a float32 background (H, W, 3) with opacity alpha (H, W): uint8 RGB (H, W, 3)."""
    if background.shape != (*alpha.shape, 3):
        raise ValueError(f"composite: expected background of shape {(*alpha.shape, 3)}, got {background.shape}")
    smoke = np.asarray(SMOKE_COLOURS[params.smoke_colour], dtype=np.float32)
    base = background[:, :1] if background.strides[1] == 0 else background  # (H, 1, 3) for a per-row background
    rgb = np.multiply(alpha[..., None], np.float32(255.0) * (smoke - base), dtype=np.float32)  # (H, W, 3)
    rgb += np.float32(255.0) * base + np.float32(0.5)
    return rgb.astype(np.uint8)


def render_smoke(density: np.ndarray, params: RenderParams, background: np.ndarray | None = None) -> np.ndarray:
    """Composite the smoke of an image-layout density (H, W) over the background: uint8 RGB (H, W, 3).

    `background` (float32 (H, W, 3), from `background_image`) may be passed to reuse it across frames.
    """
    density = np.asarray(density)
    if density.ndim != 2:
        raise ValueError(f"render_smoke: expected density of shape (H, W), got {density.shape}")
    if not np.all(np.isfinite(density)):
        raise ValueError("render_smoke: expected a finite density, got NaN or Inf values")
    bg = background_image(params, *density.shape) if background is None else background
    return composite(smoke_alpha(density, params.gain), params, bg)
