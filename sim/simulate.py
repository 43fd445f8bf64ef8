"""Run a scene: force-field warm-up, source placement where |u| is high, then one state per output frame
(Dissertation Alg. 4.1, Sec. 7.1.1)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from smoke_video.sim.forces import static_force
from smoke_video.sim.grid import centred_velocity
from smoke_video.sim.guide import GuideField
from smoke_video.sim.params import SimParams
from smoke_video.sim.sources import disc_coverage, place_sources
from smoke_video.sim.state import SmokeState
from smoke_video.sim.step import SceneFields, step


def _check_obstacle(params: SimParams, obstacle: np.ndarray | None) -> np.ndarray | None:
    if obstacle is None:
        return None
    obstacle = np.asarray(obstacle)
    if obstacle.shape != (params.height, params.width):
        raise ValueError(
            f"simulate: expected an obstacle mask of shape {(params.height, params.width)}, got {obstacle.shape}"
        )
    if params.projection != "cg":
        raise ValueError("simulate: an obstacle needs SimParams(projection='cg'), got projection='direct'")
    return obstacle.astype(bool)


def warm_up(
    params: SimParams,
    rng: np.random.Generator,
    obstacle: np.ndarray | None = None,
    guide: GuideField | None = None,
) -> tuple[SmokeState, SimParams, SceneFields]:
    """Spin up the force field for params.warmup_steps without smoke, then fix the sources.

    Returns the warmed-up state, the params with `sources` resolved (explicit discs, so the
    scene can be re-run or recorded), and the scene fields for `step`. `rng` is used only for
    the source placement.
    """
    solid = _check_obstacle(params, obstacle)
    if guide is not None:
        guide.check(params.height, params.width)
    fu, fv = static_force(params)
    fields = SceneFields(force_u=fu, force_v=fv, solid=solid)
    state = SmokeState.zeros(params.height, params.width, params.dtype)
    for _ in range(params.warmup_steps):
        state = step(state, params, params.dt, fields, guide)
    sources = params.sources
    if sources is None:
        uc, vc = centred_velocity(state.u, state.v)
        radius = params.source_radius * min(params.height, params.width)
        sources = place_sources(
            np.hypot(uc, vc), rng, params.n_sources, radius, solid, max_height=params.source_max_height
        )
        params = params.replace(sources=sources)
    emission = disc_coverage(params.height, params.width, sources)
    if solid is not None:
        emission[solid] = 0.0
    fields = SceneFields(force_u=fu, force_v=fv, emission=emission.astype(params.dtype), solid=solid)
    return state, params, fields


def run_frames(
    state: SmokeState,
    params: SimParams,
    fields: SceneFields,
    n_frames: int,
    steps_per_frame: int = 1,
    guide: GuideField | None = None,
) -> Iterator[SmokeState]:
    """Yield `n_frames` states from a warmed-up scene (`warm_up`'s output), one every `steps_per_frame` steps."""
    if not isinstance(n_frames, int) or n_frames < 0:
        raise ValueError(f"simulate: expected n_frames >= 0, got {n_frames!r}")
    if not isinstance(steps_per_frame, int) or steps_per_frame < 1:
        raise ValueError(f"simulate: expected steps_per_frame >= 1, got {steps_per_frame!r}")
    for _ in range(n_frames):
        for _ in range(steps_per_frame):
            state = step(state, params, params.dt, fields, guide)
        yield state


def simulate(
    params: SimParams,
    rng: np.random.Generator,
    n_frames: int,
    steps_per_frame: int = 1,
    obstacle: np.ndarray | None = None,
    guide: GuideField | None = None,
) -> Iterator[SmokeState]:
    """Yield `n_frames` states, one after every `steps_per_frame` steps of dt = params.dt.

    Sources are placed after the warm-up (see `warm_up`); the first yielded state is
    `steps_per_frame` steps after the sources start. `obstacle` is a y-up (H, W) bool mask
    (needs projection="cg"); `guide` steers the flow (eq. 5.11-5.12). Same params and rng
    state give bit-identical states.

    To record where the sources went, call `warm_up` and `run_frames` yourself: `warm_up`
    returns the params with the sources resolved (rng is only used for the placement), and
    `simulate(resolved, any_rng, ...)` yields exactly the frames of `simulate(params, rng, ...)`.
    """
    if not isinstance(n_frames, int) or n_frames < 0:
        raise ValueError(f"simulate: expected n_frames >= 0, got {n_frames!r}")
    state, params, fields = warm_up(params, rng, obstacle, guide)
    yield from run_frames(state, params, fields, n_frames, steps_per_frame, guide)
