"""One time step of 2D incompressible inviscid smoke (Dissertation Alg. 4.1; Stam 1999; Fedkiw et al. 2001)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smoke_video.sim.advect import advect_maccormack, advect_velocity, restore_mass
from smoke_video.sim.forces import buoyancy_force, density_wind_force, vorticity_confinement
from smoke_video.sim.guide import GuideField, guide_force
from smoke_video.sim.kernels import add_forces_fast, advect_maccormack_fast, advect_velocity_fast
from smoke_video.sim.params import SimParams
from smoke_video.sim.project import close_solid_faces, project_cg, project_direct_inplace
from smoke_video.sim.sources import dissipate, emit
from smoke_video.sim.state import SmokeState


class SimulationDiverged(FloatingPointError):
    """Raised when a field becomes NaN or Inf; the message names the step and the parameters."""


@dataclass(frozen=True)
class SceneFields:
    """Fixed per-scene inputs of `step`, built once by `simulate` (all y-up, dtype of the params)."""

    force_u: np.ndarray | None = None  # (H, W-1) static acceleration on interior u faces (jet + noise)
    force_v: np.ndarray | None = None  # (H-1, W) static acceleration on interior v faces
    emission: np.ndarray | None = None  # (H, W) source coverage in [0, 1]; rho += source_rate * dt * emission
    solid: np.ndarray | None = None  # (H, W) bool obstacle mask (True = solid); needs projection "cg"


def substeps(state: SmokeState, params: SimParams, dt: float) -> int:
    """CFL substep count: ceil(max|u| dt / cfl), at least 1, at most params.max_substeps."""
    vmax = max(float(np.abs(state.u).max()), float(np.abs(state.v).max()))
    if not math.isfinite(vmax):
        return 1  # NaN/Inf: `step` reports it
    return int(min(max(math.ceil(vmax * dt / params.cfl), 1), params.max_substeps))


def _check_finite(state: SmokeState, params: SimParams, step_number: int) -> None:
    for name in ("u", "v", "density"):
        if not math.isfinite(float(getattr(state, name).sum(dtype=np.float64))):
            raise SimulationDiverged(
                f"simulation diverged at step {step_number} (t={state.time:.4g}): non-finite values in "
                f"{name}; parameters: {params}"
            )


def _transport_density(density, u, v, dt, params: SimParams, advect) -> np.ndarray:
    """MacCormack advection of the density, its mass restored (`conserve_mass`), then dissipation."""
    mass = float(density.sum(dtype=np.float64)) if params.conserve_mass else 0.0
    density = advect(density, u, v, dt)
    if params.conserve_mass:
        density = restore_mass(density, mass)
    if params.density_dissipation != 0.0:
        density = dissipate(density, params.density_dissipation, dt)
    return density


def substep(
    state: SmokeState, params: SimParams, dt: float, fields: SceneFields, guide: GuideField | None
) -> SmokeState:
    """Emit, advect velocity, add forces, project, advect density (Alg. 4.1 lines 4-23), one CFL-safe dt.

    Runs the compiled kernels (`kernels.py`); `reference_substep` is the same step in NumPy.
    """
    density = state.density
    if fields.emission is not None and params.source_rate != 0.0:
        density = emit(density, fields.emission, params.source_rate, dt)
    u, v = advect_velocity_fast(state.u, state.v, dt)
    extra = guide_force(guide, u, v, density, dt) if guide is not None else None
    wind = 0.0, 0.0
    if params.wind_density_weight != 0.0 and params.wind_strength != 0.0:
        a = params.wind_density_weight * params.wind_strength
        wind = a * math.cos(params.wind_angle), a * math.sin(params.wind_angle)
    keep = 1.0 - params.velocity_damping * dt
    add_forces_fast(
        u, v, density, fields.force_u, fields.force_v, params.buoyancy, wind, params.vorticity_eps, dt, keep, extra
    )
    if fields.solid is not None:
        u, v = close_solid_faces(u, v, fields.solid)
    if params.projection == "direct" and fields.solid is None:
        project_direct_inplace(u, v)
    else:
        u, v, _ = project_cg(u, v, fields.solid, params.cg_tol, params.cg_max_iter)
    density = _transport_density(density, u, v, dt, params, advect_maccormack_fast)
    if fields.solid is not None:
        density = np.where(fields.solid, 0.0, density).astype(density.dtype)
    return SmokeState(u=u, v=v, density=density, time=state.time + dt, step_index=state.step_index)


def reference_substep(
    state: SmokeState, params: SimParams, dt: float, fields: SceneFields, guide: GuideField | None
) -> SmokeState:
    """`substep` written with the NumPy reference operators (readable; ~10x slower, used to test the kernels)."""
    density = state.density
    if fields.emission is not None and params.source_rate != 0.0:
        density = emit(density, fields.emission, params.source_rate, dt)
    u, v = advect_velocity(state.u, state.v, dt)
    fu = np.zeros((u.shape[0], u.shape[1] - 2), u.dtype)
    fv = buoyancy_force(density, params.buoyancy)
    if fields.force_u is not None:
        fu += fields.force_u
        fv += fields.force_v
    if params.wind_density_weight != 0.0 and params.wind_strength != 0.0:
        wu, wv = density_wind_force(density, params)
        fu += wu
        fv += wv
    if params.vorticity_eps != 0.0:
        cu, cv = vorticity_confinement(u, v, params.vorticity_eps)
        fu += cu
        fv += cv
    if guide is not None:
        gu, gv = guide_force(guide, u, v, density, dt)
        fu += gu
        fv += gv
    keep = 1.0 - params.velocity_damping * dt
    u[:, 1:-1] = (u[:, 1:-1] + dt * fu) * keep
    v[1:-1, :] = (v[1:-1, :] + dt * fv) * keep
    if fields.solid is not None:
        u, v = close_solid_faces(u, v, fields.solid)
        u, v, _ = project_cg(u, v, fields.solid, params.cg_tol, params.cg_max_iter)
    else:
        u, v = project_cg(u, v, None, params.cg_tol, params.cg_max_iter)[:2]
    density = _transport_density(density, u, v, dt, params, advect_maccormack)
    if fields.solid is not None:
        density = np.where(fields.solid, 0.0, density).astype(density.dtype)
    return SmokeState(u=u, v=v, density=density, time=state.time + dt, step_index=state.step_index)


def step(
    state: SmokeState,
    params: SimParams,
    dt: float | None = None,
    fields: SceneFields | None = None,
    guide: GuideField | None = None,
) -> SmokeState:
    """Advance `state` by `dt` (default params.dt) with CFL substepping; pure: returns a new state.

    Raises SimulationDiverged naming the step and parameters if any field turns NaN/Inf.
    """
    dt = params.dt if dt is None else float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"step: expected dt > 0, got {dt!r}")
    fields = SceneFields() if fields is None else fields
    if fields.solid is not None and params.projection == "direct":
        raise ValueError("step: an obstacle needs SimParams(projection='cg'), got projection='direct'")
    _check_finite(state, params, state.step_index + 1)
    n = substeps(state, params, dt)
    for _ in range(n):
        state = substep(state, params, dt / n, fields, guide)
    _check_finite(state, params, state.step_index + 1)  # kernels clamp NaN positions, so NaN cannot crash them
    return state.replace(step_index=state.step_index + 1)
