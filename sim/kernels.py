"""Compiled (numba) inner loops of `step`: the same schemes as the NumPy reference operators
(`advect.py`, `forces.py`, `project.py`), fused into one pass over the grid each.

- advection: semi-Lagrangian RK2 velocity advection (Stam 1999), MacCormack with the Selle et
  al. (2008) clamp, bilinear sampling;
- forces: buoyancy, jet/noise field, density-weighted wind, vorticity confinement (eq. 3.13),
  damping, added in place to the advected velocity;
- projection helpers: MAC divergence and gradient subtraction.

They agree with the references to float32 round-off (tests/sim/test_physics_kernels.py).
Compiled on first use and cached on disk (`cache=True`). Compiled with `parallel=True` (its
code generation is ~2.7x faster than plain `njit` for these loops even on one thread) but run
on ONE thread unless `set_threads(n)` says otherwise: the dataset builder runs one scene per
process, and threads inside each process would oversubscribe the cores (measured: a 2-thread
kernel beside another busy process ran ~10x slower).

Strict IEEE, no fast-math: LLVM's 'reassoc'/'contract' flags would let sums be reordered and
multiply-adds fused differently per CPU (SIMD width, FMA), so one seed could give different
bytes on different machines. Measured at 384^2 on the 2-core VM: fast-math (minus nnan/ninf)
saved ~8% of advection + forces + projection (7.6 vs 8.3 ms per step).
"""

from __future__ import annotations

import numba
import numpy as np


_THREADS = [1]  # threads for the parallel kernels; see set_threads


def set_threads(n: int) -> None:
    """Let the simulator kernels use `n` threads (default 1; at most numba.config.NUMBA_NUM_THREADS)."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"set_threads: expected an integer >= 1, got {n!r}")
    _THREADS[0] = min(n, numba.config.NUMBA_NUM_THREADS)


def use_threads() -> None:
    """Apply the `set_threads` count to numba's parallel regions started from this thread."""
    numba.set_num_threads(_THREADS[0])


@numba.njit(inline="always")
def _clamp(a, lo, hi):
    """Clamp to [lo, hi]; NaN maps to lo, so a NaN position never indexes out of bounds."""
    return a if (a >= lo and a <= hi) else (hi if a > hi else lo)


@numba.njit(inline="always")
def _bilinear(f, gx, gy):
    """Bilinear sample of f at grid coordinates (gx, gy), clamped to the grid (edge repeats)."""
    h, w = f.shape
    gx = _clamp(gx, 0.0, w - 1.0)
    gy = _clamp(gy, 0.0, h - 1.0)
    i0 = int(gx)
    j0 = int(gy)
    fx = gx - i0
    fy = gy - j0
    i1 = i0 + 1 if i0 < w - 1 else i0
    j1 = j0 + 1 if j0 < h - 1 else j0
    a = f[j0, i0] + fx * (f[j0, i1] - f[j0, i0])
    b = f[j1, i0] + fx * (f[j1, i1] - f[j1, i0])
    return a + fy * (b - a)


@numba.njit(inline="always")
def _velocity(u, v, x, y):
    """MAC velocity at (x, y) (u at offset (0, 0.5), v at (0.5, 0))."""
    return _bilinear(u, x, y - 0.5), _bilinear(v, x - 0.5, y)


@numba.njit(inline="always")
def _trace(u, v, x, y, vx, vy, dt, w, h):
    """RK2 midpoint trace over -dt from (x, y) with start velocity (vx, vy), clamped to the box."""
    xm = _clamp(x - 0.5 * dt * vx, 0.0, w)
    ym = _clamp(y - 0.5 * dt * vy, 0.0, h)
    um, vm = _velocity(u, v, xm, ym)
    return _clamp(x - dt * um, 0.0, w), _clamp(y - dt * vm, 0.0, h)


@numba.njit(parallel=True, cache=True)
def _advect_velocity(u, v, dt, u_out, v_out):
    h = u.shape[0]
    w = v.shape[1]
    for j in numba.prange(h):
        for i in range(1, w):
            vx = u[j, i]
            vy = 0.25 * (v[j, i - 1] + v[j, i] + v[j + 1, i - 1] + v[j + 1, i])
            bx, by = _trace(u, v, float(i), j + 0.5, vx, vy, dt, w, h)
            u_out[j, i] = _bilinear(u, bx, by - 0.5)
    for j in numba.prange(1, h):
        for i in range(w):
            vx = 0.25 * (u[j - 1, i] + u[j - 1, i + 1] + u[j, i] + u[j, i + 1])
            vy = v[j, i]
            bx, by = _trace(u, v, i + 0.5, float(j), vx, vy, dt, w, h)
            v_out[j, i] = _bilinear(v, bx - 0.5, by)


@numba.njit(parallel=True, cache=True)
def _maccormack(f, u, v, dt, forward, lo, hi, out):
    h, w = f.shape
    for j in numba.prange(h):
        for i in range(w):
            vx = 0.5 * (u[j, i] + u[j, i + 1])
            vy = 0.5 * (v[j, i] + v[j + 1, i])
            bx, by = _trace(u, v, i + 0.5, j + 0.5, vx, vy, dt, w, h)
            gx = _clamp(bx - 0.5, 0.0, w - 1.0)
            gy = _clamp(by - 0.5, 0.0, h - 1.0)
            i0 = int(gx)
            j0 = int(gy)
            i1 = i0 + 1 if i0 < w - 1 else i0
            j1 = j0 + 1 if j0 < h - 1 else j0
            tx = gx - i0
            a = f[j0, i0] + tx * (f[j0, i1] - f[j0, i0])
            b = f[j1, i0] + tx * (f[j1, i1] - f[j1, i0])
            forward[j, i] = a + (gy - j0) * (b - a)
            lo[j, i] = min(min(f[j0, i0], f[j0, i1]), min(f[j1, i0], f[j1, i1]))
            hi[j, i] = max(max(f[j0, i0], f[j0, i1]), max(f[j1, i0], f[j1, i1]))
    for j in numba.prange(h):
        for i in range(w):
            vx = 0.5 * (u[j, i] + u[j, i + 1])
            vy = 0.5 * (v[j, i] + v[j + 1, i])
            fx, fy = _trace(u, v, i + 0.5, j + 0.5, vx, vy, -dt, w, h)
            back = _bilinear(forward, fx - 0.5, fy - 0.5)
            out[j, i] = _clamp(forward[j, i] + 0.5 * (f[j, i] - back), lo[j, i], hi[j, i])


def advect_velocity_fast(u: np.ndarray, v: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Compiled `advect.advect_velocity`: semi-Lagrangian RK2 self-advection; wall faces stay 0."""
    use_threads()
    u_out = np.zeros_like(u)
    v_out = np.zeros_like(v)
    _advect_velocity(np.ascontiguousarray(u), np.ascontiguousarray(v), float(dt), u_out, v_out)
    return u_out, v_out


def advect_maccormack_fast(f: np.ndarray, u: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """Compiled `advect.advect_maccormack`: MacCormack + min/max clamp of a cell scalar."""
    use_threads()
    f = np.ascontiguousarray(f)
    forward = np.empty_like(f)
    lo = np.empty_like(f)
    hi = np.empty_like(f)
    out = np.empty_like(f)
    _maccormack(f, np.ascontiguousarray(u), np.ascontiguousarray(v), float(dt), forward, lo, hi, out)
    return out


@numba.njit(parallel=True, cache=True)
def _vorticity_force(u, v, eps, fx, fy, omega):
    """Vorticity confinement at cell centres, as `forces.vorticity_confinement` before face averaging."""
    h = u.shape[0]
    w = v.shape[1]
    for j in numba.prange(h):  # cell-centred curl: mean of the 4 corner nodes (0 on the walls)
        for i in range(w):
            s = 0.0
            for dj in range(2):
                for di in range(2):
                    jn = j + dj
                    i_n = i + di
                    if 0 < jn < h and 0 < i_n < w:
                        s += (v[jn, i_n] - v[jn, i_n - 1]) - (u[jn, i_n] - u[jn - 1, i_n])
            omega[j, i] = 0.25 * s
    peak = 0.0
    for j in range(h):
        for i in range(w):
            peak = max(peak, abs(omega[j, i]))
    tiny = 1e-6 * (peak + 1e-30)
    for j in numba.prange(h):
        for i in range(w):
            if i == 0:
                gx = abs(omega[j, 1]) - abs(omega[j, 0])
            elif i == w - 1:
                gx = abs(omega[j, w - 1]) - abs(omega[j, w - 2])
            else:
                gx = 0.5 * (abs(omega[j, i + 1]) - abs(omega[j, i - 1]))
            if j == 0:
                gy = abs(omega[1, i]) - abs(omega[0, i])
            elif j == h - 1:
                gy = abs(omega[h - 1, i]) - abs(omega[h - 2, i])
            else:
                gy = 0.5 * (abs(omega[j + 1, i]) - abs(omega[j - 1, i]))
            norm = np.sqrt(gx * gx + gy * gy) + tiny
            fx[j, i] = eps * (gy / norm) * omega[j, i]
            fy[j, i] = -eps * (gx / norm) * omega[j, i]


@numba.njit(parallel=True, cache=True)
def _apply_forces(u, v, rho, static_u, static_v, cx, cy, buoy, wdx, wdy, dt, keep, has_static, has_vc):
    h = u.shape[0]
    w = v.shape[1]
    for j in numba.prange(h):
        for i in range(1, w):
            f = wdx * 0.5 * (rho[j, i - 1] + rho[j, i])
            if has_static:
                f += static_u[j, i - 1]
            if has_vc:
                f += 0.5 * (cx[j, i - 1] + cx[j, i])
            u[j, i] = (u[j, i] + dt * f) * keep
    for j in numba.prange(1, h):
        for i in range(w):
            f = (buoy + wdy) * 0.5 * (rho[j - 1, i] + rho[j, i])
            if has_static:
                f += static_v[j - 1, i]
            if has_vc:
                f += 0.5 * (cy[j - 1, i] + cy[j, i])
            v[j, i] = (v[j, i] + dt * f) * keep


def add_forces_fast(
    u: np.ndarray,
    v: np.ndarray,
    density: np.ndarray,
    static_u: np.ndarray | None,
    static_v: np.ndarray | None,
    buoyancy: float,
    wind_density: tuple[float, float],
    vorticity_eps: float,
    dt: float,
    keep: float,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    """In place: u, v <- (u, v + dt * (buoyancy + static + density wind + confinement [+ extra])) * keep.

    Confinement is computed from the incoming (advected) velocity; `extra` = (fu (H, W-1),
    fv (H-1, W)) is any further interior-face acceleration (e.g. the guide force).
    """
    use_threads()
    h, w = density.shape
    has_vc = vorticity_eps != 0.0
    cx = np.empty((h, w), u.dtype) if has_vc else np.empty((1, 1), u.dtype)
    cy = np.empty_like(cx)
    if has_vc:
        _vorticity_force(u, v, float(vorticity_eps), cx, cy, np.empty((h, w), np.float64))
    if extra is not None:
        u[:, 1:-1] += dt * extra[0]
        v[1:-1, :] += dt * extra[1]
    has_static = static_u is not None
    su = static_u if has_static else np.empty((1, 1), u.dtype)
    sv = static_v if has_static else np.empty((1, 1), u.dtype)
    _apply_forces(
        u,
        v,
        density,
        su,
        sv,
        cx,
        cy,
        float(buoyancy),
        float(wind_density[0]),
        float(wind_density[1]),
        float(dt),
        float(keep),
        has_static,
        has_vc,
    )


@numba.njit(parallel=True, cache=True)
def _divergence(u, v, out):
    h, w = out.shape
    for j in numba.prange(h):
        for i in range(w):
            out[j, i] = (u[j, i + 1] - u[j, i]) + (v[j + 1, i] - v[j, i])


@numba.njit(parallel=True, cache=True)
def _subtract_gradient(u, v, p):
    h, w = p.shape
    for j in numba.prange(h):
        for i in range(1, w):
            u[j, i] -= p[j, i] - p[j, i - 1]
    for j in numba.prange(1, h):
        for i in range(w):
            v[j, i] -= p[j, i] - p[j - 1, i]


def divergence_fast(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Compiled `grid.divergence`: cell divergence (H, W)."""
    use_threads()
    out = np.empty((u.shape[0], v.shape[1]), u.dtype)
    _divergence(u, v, out)
    return out


def subtract_gradient_inplace(u: np.ndarray, v: np.ndarray, p: np.ndarray) -> None:
    """In place: u -= grad p on the interior faces (compiled `project.subtract_gradient`)."""
    use_threads()
    _subtract_gradient(u, v, p.astype(u.dtype, copy=False))
