"""Pressure projection on the MAC grid (Dissertation eq. 3.9-3.11; Bridson 2015, ch. 5).

Solves L p = div u* with the 5-point Laplacian L and Neumann walls, then u = u* - grad p
(dt / rho folded into p). Two solvers:

- `project_direct`: the box without obstacles. The Neumann 5-point Laplacian is diagonalised
  by the DCT-II (eigenvalues 2 cos(pi k / N) - 2 per axis), so one forward and one inverse
  `scipy.fft.dctn` solve it exactly to round-off (Schumann & Sweet 1976).
- `project_cg`: solid obstacles given as a boolean cell mask (True = solid). Faces touching a
  solid cell are closed (u.n = 0); the pressure system on the fluid cells is solved by
  preconditioned CG in float64, preconditioned with the box's DCT solver. The fluid region is
  assumed connected (one pressure constant); enclosed pockets need zero net divergence.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft

from smoke_video.sim.grid import divergence
from smoke_video.sim.kernels import divergence_fast, subtract_gradient_inplace


@functools.lru_cache(maxsize=16)
def neumann_eigenvalues(height: int, width: int, dtype: str) -> np.ndarray:
    """Eigenvalues (H, W) of the Neumann 5-point Laplacian in the DCT-II basis; entry [0, 0] set to 1 (null mode)."""
    ky = 2.0 * np.cos(np.pi * np.arange(height) / height) - 2.0
    kx = 2.0 * np.cos(np.pi * np.arange(width) / width) - 2.0
    lam = ky[:, None] + kx[None, :]
    lam[0, 0] = 1.0
    lam = lam.astype(dtype)
    lam.setflags(write=False)
    return lam


def solve_poisson_neumann(b: np.ndarray) -> np.ndarray:
    """Solve L p = b (Neumann box, zero-mean p) by DCT-II; the mean of b is dropped."""
    lam = neumann_eigenvalues(b.shape[0], b.shape[1], b.dtype.name)
    bh = scipy.fft.dctn(b, type=2, norm="ortho", workers=1)
    bh /= lam
    bh[0, 0] = 0.0
    return scipy.fft.idctn(bh, type=2, norm="ortho", workers=1)


def subtract_gradient(u: np.ndarray, v: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u - grad p on the interior faces (wall faces unchanged)."""
    u = u.copy()
    v = v.copy()
    u[:, 1:-1] -= (p[:, 1:] - p[:, :-1]).astype(u.dtype, copy=False)
    v[1:-1, :] -= (p[1:, :] - p[:-1, :]).astype(v.dtype, copy=False)
    return u, v


def project_direct(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact projection in the closed box (no obstacles) by a DCT Poisson solve; returns new (u, v).

    The solve runs in the fields' dtype: in float32 max |div| / max |u| stays ~1e-6.
    """
    u = np.array(u, order="C")
    v = np.array(v, order="C")
    project_direct_inplace(u, v)
    return u, v


def project_direct_inplace(u: np.ndarray, v: np.ndarray) -> None:
    """`project_direct` overwriting C-contiguous u and v (used inside `step` on fresh arrays)."""
    subtract_gradient_inplace(u, v, solve_poisson_neumann(divergence_fast(u, v)))


def open_faces(solid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Masks of interior faces between two fluid cells: u faces (H, W-1), v faces (H-1, W)."""
    fluid = ~solid
    return fluid[:, 1:] & fluid[:, :-1], fluid[1:, :] & fluid[:-1, :]


def close_solid_faces(u: np.ndarray, v: np.ndarray, solid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero every face that touches a solid cell or a wall (u.n = 0 on all solid boundaries)."""
    ux, vy = open_faces(solid)
    u = u.copy()
    v = v.copy()
    u[:, [0, -1]] = 0.0
    v[[0, -1], :] = 0.0
    u[:, 1:-1] *= ux
    v[1:-1, :] *= vy
    return u, v


def masked_laplacian(p: np.ndarray, ux: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """5-point Laplacian over open faces only (Neumann at walls and obstacles)."""
    fx = ux * (p[:, 1:] - p[:, :-1])
    fy = vy * (p[1:, :] - p[:-1, :])
    lap = np.zeros_like(p)
    lap[:, :-1] += fx
    lap[:, 1:] -= fx
    lap[:-1, :] += fy
    lap[1:, :] -= fy
    return lap


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Inner product without BLAS (np.vdot's threads spin for ~10x its cost on a busy 2-core machine)."""
    return float((a * b).sum())


def project_cg(
    u: np.ndarray, v: np.ndarray, solid: np.ndarray | None = None, tol: float = 1e-8, max_iter: int = 500
) -> tuple[np.ndarray, np.ndarray, int]:
    """Projection with solid cells by PCG (Hestenes & Stiefel 1952), DCT box preconditioner; returns (u, v, iters).

    Raises RuntimeError naming the residual if `max_iter` iterations do not reach `tol`.
    """
    h, w = u.shape[0], v.shape[1]
    solid = np.zeros((h, w), bool) if solid is None else np.asarray(solid, bool)
    if solid.shape != (h, w):
        raise ValueError(f"project_cg: expected an obstacle mask of shape {(h, w)}, got {solid.shape}")
    fluid = ~solid
    ux, vy = open_faces(solid)
    u, v = close_solid_faces(u, v, solid)
    rhs = -divergence(u, v).astype(np.float64)  # solve A p = -div with A = -L (positive semi-definite)
    n_fluid = max(int(fluid.sum()), 1)
    rhs[fluid] -= rhs[fluid].sum() / n_fluid
    rhs[solid] = 0.0
    scale = float(np.abs(rhs).max())
    p = np.zeros((h, w), np.float64)
    if scale == 0.0:
        return u, v, 0
    r = rhs.copy()
    z = -solve_poisson_neumann(r) * fluid
    d = z.copy()
    rz = _dot(r, z)
    iters = 0
    for iters in range(1, max_iter + 1):
        ad = -masked_laplacian(d, ux, vy)
        alpha = rz / _dot(d, ad)
        p += alpha * d
        r -= alpha * ad
        if float(np.abs(r).max()) <= tol * scale:
            break
        z = -solve_poisson_neumann(r) * fluid
        rz_new = _dot(r, z)
        d = z + (rz_new / rz) * d
        rz = rz_new
    else:
        raise RuntimeError(
            f"project_cg: no convergence in {max_iter} iterations (max residual {np.abs(r).max():.3g}, "
            f"target {tol * scale:.3g}); raise cg_max_iter or check that the fluid region is connected"
        )
    fx = ux * (p[:, 1:] - p[:, :-1])
    fy = vy * (p[1:, :] - p[:-1, :])
    u[:, 1:-1] -= fx.astype(u.dtype)
    v[1:-1, :] -= fy.astype(v.dtype)
    return u, v, iters
