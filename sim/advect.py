"""Advection on the MAC grid: semi-Lagrangian with an RK2 backtrace (Stam 1999) and MacCormack
with the Selle et al. (2008) limiter, bilinear sampling (Dissertation eq. 3.5-3.8)."""

from __future__ import annotations

import numpy as np

from smoke_video.sim.grid import (
    CENTRE_OFFSET,
    U_OFFSET,
    V_OFFSET,
    bilinear,
    bilinear_with_bounds,
    centred_velocity,
    face_positions,
    sample_velocity,
    u_at_v_faces,
    v_at_u_faces,
)


def trace_rk2(
    u: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint (RK2) trace of points (x, y) with start velocity (vx, vy) over -dt (dt > 0 traces upstream).

    Positions are clamped to the box [0, W] x [0, H] (solid walls).
    """
    h, w = u.shape[0], v.shape[1]
    half = 0.5 * dt
    xm = np.clip(x - half * vx, 0.0, w)
    ym = np.clip(y - half * vy, 0.0, h)
    um, vm = sample_velocity(u, v, xm, ym)
    return np.clip(x - dt * um, 0.0, w), np.clip(y - dt * vm, 0.0, h)


def advect_velocity(u: np.ndarray, v: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Semi-Lagrangian self-advection of MAC velocity (eq. 3.5); wall faces stay 0."""
    h, w = u.shape[0], v.shape[1]
    dtype = u.dtype
    xu, yu = face_positions(h, w - 1, (1.0, 0.5), dtype)  # interior u faces, (H, W-1)
    bx, by = trace_rk2(u, v, xu, yu, u[:, 1:-1], v_at_u_faces(v), dt)
    u_new = np.zeros_like(u)
    u_new[:, 1:-1] = bilinear(u, bx, by, U_OFFSET)
    xv, yv = face_positions(h - 1, w, (0.5, 1.0), dtype)  # interior v faces, (H-1, W)
    bx, by = trace_rk2(u, v, xv, yv, u_at_v_faces(u), v[1:-1, :], dt)
    v_new = np.zeros_like(v)
    v_new[1:-1, :] = bilinear(v, bx, by, V_OFFSET)
    return u_new, v_new


def advect_scalar(f: np.ndarray, u: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """Semi-Lagrangian advection of a cell-centred scalar (H, W) by MAC velocity."""
    h, w = f.shape
    x, y = face_positions(h, w, CENTRE_OFFSET, f.dtype)
    uc, vc = centred_velocity(u, v)
    bx, by = trace_rk2(u, v, x, y, uc, vc, dt)
    return bilinear(f, bx, by, CENTRE_OFFSET)


def advect_maccormack(f: np.ndarray, u: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """MacCormack advection of a cell scalar, clamped to the backtrace stencil's min/max (Selle et al. 2008)."""
    h, w = f.shape
    x, y = face_positions(h, w, CENTRE_OFFSET, f.dtype)
    uc, vc = centred_velocity(u, v)
    bx, by = trace_rk2(u, v, x, y, uc, vc, dt)
    forward, lo, hi = bilinear_with_bounds(f, bx, by, CENTRE_OFFSET)
    fx, fy = trace_rk2(u, v, x, y, uc, vc, -dt)
    back = bilinear(forward, fx, fy, CENTRE_OFFSET)
    corrected = forward + 0.5 * (f - back)
    return np.clip(corrected, lo, hi)


def restore_mass(f: np.ndarray, mass: float) -> np.ndarray:
    """f scaled so that its sum is `mass` (float64 sum): undoes the mass an advection step gained or lost.

    MacCormack with the min/max clamp and the wall-clamped backtrace is not conservative (a clip
    gains up to ~25 % at 64^2 without this); a global rescale restores the mass exactly while
    keeping f >= 0 and the shape of the field (Dissertation Sec. 3.2 leaves conservation open).
    A field with no mass, or a target <= 0, is returned unchanged.
    """
    current = float(f.sum(dtype=np.float64))
    if not (current > 0.0 and mass > 0.0):
        return f
    return f * f.dtype.type(mass / current)
