"""Text prompt of a scene from its render and its motion, so text conditioning carries information (Sec. 7.1).

The prompt names what the video shows: how thick the smoke looks (opacity gain), its
colour, its background, and how it moves — the forcing family (wind-blown vs turbulent)
and the compass direction in which the smoke drifts, measured as the density-weighted
mean velocity over the stored clip. Every word is in `smoke_video.text.DEFAULT_WORDS`, so
the offline tokenizer gives one token per word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smoke_video.sim.render import RenderParams


# Opacity gain thresholds -> thickness word (upper bounds, ascending).
THICKNESS_WORDS: tuple[tuple[float, str], ...] = ((2.5, "thin"), (4.5, "soft"), (math.inf, "thick"))

# Drift directions (y up, angle in degrees from +x, counter-clockwise) -> words; 45-degree sectors.
DIRECTION_WORDS: tuple[str, ...] = (
    "rightward",
    "up and right",
    "upward",
    "up and left",
    "leftward",
    "down and left",
    "down",
    "down and right",
)

# Forcing family -> (motion verb, phrase describing the force); unknown families fall back to "flowing".
FAMILY_WORDS: dict[str, tuple[str, str]] = {
    "wind": ("drifting", "blowing in strong wind"),
    "noise": ("swirling", "turbulent"),
}

# A drift slower than this fraction of the clip's mean smoke speed counts as no net drift ("calm").
MIN_DRIFT_FRACTION = 0.15


@dataclass(frozen=True)
class MotionSummary:
    """How the smoke of one clip moves, in the y-up frame of the simulator's velocities."""

    family: str  # forcing family name (SimParams.family)
    drift_u: float  # density-weighted mean rightward velocity over the clip
    drift_v: float  # density-weighted mean upward velocity over the clip
    mean_speed: float  # density-weighted mean speed |u| over the clip (>= |drift|)


class DriftMeter:
    """Accumulates density-weighted velocity over frames into a MotionSummary (no frames kept)."""

    def __init__(self) -> None:
        self.mass = self.u = self.v = self.speed = 0.0

    def add(self, density: np.ndarray, u: np.ndarray, v: np.ndarray) -> None:
        """Add one or more frames of density, u (rightward) and v (upward), any matching shape."""
        rho = np.maximum(density, 0.0)
        self.mass += float(rho.sum())
        self.u += float((rho * u).sum())
        self.v += float((rho * v).sum())
        self.speed += float((rho * np.hypot(u, v)).sum())

    def summary(self, family: str) -> MotionSummary:
        """The density-weighted means so far (zeros when there was no smoke)."""
        m = self.mass if self.mass > 0.0 else 1.0
        return MotionSummary(family, round(self.u / m, 6), round(self.v / m, 6), round(self.speed / m, 6))


def thickness_word(gain: float) -> str:
    """'thin' / 'soft' / 'thick' from the render's opacity gain."""
    return next(word for bound, word in THICKNESS_WORDS if gain < bound)


def direction_word(motion: MotionSummary) -> str | None:
    """Compass word of the net drift, or None when the drift is small against the mean speed."""
    drift = math.hypot(motion.drift_u, motion.drift_v)
    if not drift > MIN_DRIFT_FRACTION * motion.mean_speed or drift == 0.0:
        return None
    angle = math.degrees(math.atan2(motion.drift_v, motion.drift_u)) % 360.0
    return DIRECTION_WORDS[int(((angle + 22.5) % 360.0) // 45.0)]


def make_prompt(render: RenderParams, motion: MotionSummary) -> str:
    """E.g. 'thick white smoke drifting up and right, blowing in strong wind, black background'."""
    verb, phrase = FAMILY_WORDS.get(motion.family, ("flowing", "gentle"))
    direction = direction_word(motion)
    movement = f"{verb} {direction}" if direction else f"calm and {verb}"
    return f"{thickness_word(render.gain)} {render.smoke_colour} smoke {movement}, {phrase}, {render.background} background"
