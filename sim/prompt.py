"""Text prompt of a scene from its render and its motion, so text conditioning carries information (Sec. 7.1).

Every word follows a measured property of the clip, with a gap between the ranges of
neighbouring words (tests/sim/test_render_prompt.py measures them on rendered scenes):

- thickness ("thin" / "soft" / "thick"): the render's smoke opacity (`render.smoke_opacity`),
  which `render.fit_gain` sets to 0.30 / 0.55 / 0.80 for the scene's word;
- colour and background: the render's colours (`render.SMOKE_COLOURS`, `render.BACKGROUNDS`);
- the verb: the coherence of the smoke's motion, |density-weighted mean velocity| / density-
  weighted mean speed over the clip: "drifting" >= 0.9, "swirling" <= 0.75, "flowing" between
  (no claim);
- the direction: the compass sector of the net drift, named only when the coherence is >= 0.5
  and the drift angle is within 15 degrees of the sector's centre (at least 7.5 degrees from
  every sector boundary).

The forcing family is not named: measured over tiny scenes, "noise" and "wind" clips overlap in
both coherence and vorticity. Every word is in `smoke_video.text.DEFAULT_WORDS`, so the
offline tokenizer gives one token per word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smoke_video.sim.render import RenderParams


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
DIRECTION_TOLERANCE = 15.0  # degrees from a sector centre within which the direction is named
MIN_DIRECTION_COHERENCE = 0.5  # below this the net drift is too small a part of the motion to name
# Coherence bounds of the verbs: "drifting" at or above DRIFTING, "swirling" at or below SWIRLING, else "flowing".
DRIFTING_COHERENCE = 0.9
SWIRLING_COHERENCE = 0.75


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


def coherence(motion: MotionSummary) -> float:
    """|mean velocity| / mean speed of the smoke over the clip, in [0, 1] (0 without motion)."""
    drift = math.hypot(motion.drift_u, motion.drift_v)
    return min(drift / motion.mean_speed, 1.0) if motion.mean_speed > 0 else 0.0


def motion_verb(motion: MotionSummary) -> str:
    """'drifting' (coherent motion), 'swirling' (the smoke turns more than it travels) or 'flowing' (between)."""
    c = coherence(motion)
    return "drifting" if c >= DRIFTING_COHERENCE else "swirling" if c <= SWIRLING_COHERENCE else "flowing"


def direction_word(motion: MotionSummary) -> str | None:
    """Compass word of the net drift, or None when the drift is weak or its angle near a sector boundary."""
    if coherence(motion) < MIN_DIRECTION_COHERENCE:
        return None
    angle = math.degrees(math.atan2(motion.drift_v, motion.drift_u)) % 360.0
    sector = int(((angle + 22.5) % 360.0) // 45.0)
    off = abs((angle - 45.0 * sector + 180.0) % 360.0 - 180.0)  # degrees from the sector centre
    return DIRECTION_WORDS[sector] if off <= DIRECTION_TOLERANCE else None


def make_prompt(render: RenderParams, motion: MotionSummary) -> str:
    """E.g. 'thick white smoke drifting up and right, black background'."""
    verb = motion_verb(motion)
    direction = direction_word(motion)
    movement = f"{verb} {direction}" if direction else verb
    return f"{render.thickness} {render.smoke_colour} smoke {movement}, {render.background} background"
