"""One scene from one seed: randomised parameters of the two forcing families (Dissertation Sec. 7.1.1), the render
look and the random streams (`scene_setup`)."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from smoke_video.sim.params import FAMILIES, SimParams
from smoke_video.sim.render import RenderParams, random_render_params


# Scene styles: "learnable" (the default: size-independent confinement, decaying smoke, sources
# below the lid) and "paper-literal" (Sec. 7.1.1 as written: confinement strength fixed in cells,
# no smoke decay, sources anywhere the flow is fast). See docs/cli.md, build-dataset, "Dataset content".
PHYSICS = ("learnable", "paper-literal")
# Confinement strengths are drawn for this grid size and scaled by min(H, W) / VORTICITY_REFERENCE_SIZE.
VORTICITY_REFERENCE_SIZE = 384
# "learnable": smoke decay per unit time (lifetime 1/rate: 60-120 steps) and the highest source centre.
DISSIPATION_RANGE = (1.0 / 100.0, 1.0 / 50.0)
SOURCE_MAX_HEIGHT = 0.5


def random_scene_params(
    rng: np.random.Generator,
    height: int,
    width: int,
    family: str | None = None,
    physics: str = "learnable",
    **overrides,
) -> SimParams:
    """Draw one scene's SimParams; `family` None picks "wind" or "noise" at random.

    "wind": an oblique jet (15-75 degrees from horizontal, either side) plus density-weighted
    wind. "noise": a global Perlin force field plus an upward jet. Forces scale with the grid
    so that a scene looks alike at 64^2 and 384^2 (speeds ~ 0.5 % of the box per unit time).
    Sources are left for `simulate` to place where |u| is high after the warm-up. `overrides`
    replace any drawn field.

    `physics` "learnable" also scales vorticity confinement with the grid (its force eps * omega
    is in cells / time^2 like the others; unscaled, it is 6x stronger relative to them at 64^2
    than at 384^2 and fills the 64^2 flow with grid-scale vortices), lets the smoke decay with a
    lifetime of 60-120 steps and keeps sources in the lower 60 % of the box, so that clips show
    moving smoke rather than a layer under the lid. "paper-literal" draws the same numbers and
    keeps Sec. 7.1.1's choices: confinement unscaled, no decay, sources anywhere.
    """
    if family is None:
        family = FAMILIES[int(rng.integers(len(FAMILIES)))]
    if family not in FAMILIES:
        raise ValueError(f"random_scene_params: expected family in {FAMILIES} or None, got {family!r}")
    if physics not in PHYSICS:
        raise ValueError(f"random_scene_params: expected physics in {PHYSICS}, got {physics!r}")
    s = min(height, width) / 128.0  # force scale: accelerations in cells/time^2 grow with the grid
    damping = float(rng.uniform(0.015, 0.03))
    common = {
        "height": height,
        "width": width,
        "buoyancy": float(rng.uniform(0.01, 0.03)) * s,
        "vorticity_eps": float(rng.uniform(0.05, 0.2)),
        "velocity_damping": damping,
        "n_sources": int(rng.integers(1, 3)),
        "source_radius": float(rng.uniform(0.03, 0.06)),
        "source_rate": float(rng.uniform(0.05, 0.15)),
        "wind_width": float(rng.uniform(0.15, 0.35)),
        "wind_offset": float(rng.uniform(-0.25, 0.25)),
    }
    if family == "wind":
        tilt = math.radians(float(rng.uniform(15.0, 75.0)))
        angle = tilt if rng.random() < 0.5 else math.pi - tilt
        params = SimParams(
            family="wind",
            wind_angle=angle,
            wind_strength=float(rng.uniform(0.006, 0.015)) * s,
            wind_density_weight=float(rng.uniform(0.5, 2.0)),
            noise_strength=0.0,
            **common,
        )
    else:
        params = SimParams(
            family="noise",
            wind_angle=math.pi / 2,
            wind_strength=float(rng.uniform(0.003, 0.008)) * s,
            wind_density_weight=float(rng.uniform(0.5, 2.0)),
            noise_strength=float(rng.uniform(0.004, 0.012)) * s,
            noise_scale=float(rng.uniform(0.2, 0.5)),
            noise_octaves=int(rng.integers(1, 4)),
            noise_seed=int(rng.integers(2**31 - 1)),
            **common,
        )
    dissipation = float(rng.uniform(*DISSIPATION_RANGE))  # drawn last: the other draws match "paper-literal"
    if physics == "learnable":
        vc_scale = min(height, width) / VORTICITY_REFERENCE_SIZE
        params = params.replace(
            vorticity_eps=params.vorticity_eps * vc_scale,
            density_dissipation=dissipation,
            source_max_height=SOURCE_MAX_HEIGHT,
        )
    return params.replace(**overrides) if overrides else params


class SceneSetup(NamedTuple):
    """Everything one seed determines before simulation; the generators are independent streams."""

    params: SimParams
    render: RenderParams
    sim_rng: np.random.Generator
    pair_rng: np.random.Generator


def scene_setup(
    seed: int,
    height: int,
    width: int,
    family: str | None = None,
    dt: float | None = None,
    physics: str = "learnable",
) -> SceneSetup:
    """Scene parameters, render look and random streams of one seed (`build-dataset` and `simulate --seed` share it).

    `family` None draws it; `dt` None keeps the drawn parameters' time step; `physics` is the scene style.
    """
    params_ss, render_ss, sim_ss, pair_ss = np.random.SeedSequence(seed).spawn(4)
    params = random_scene_params(np.random.default_rng(params_ss), height, width, family=family, physics=physics)
    if dt is not None:
        params = params.replace(dt=float(dt))
    render = random_render_params(np.random.default_rng(render_ss))
    return SceneSetup(params, render, np.random.default_rng(sim_ss), np.random.default_rng(pair_ss))
