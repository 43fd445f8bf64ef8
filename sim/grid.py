"""MAC-grid helpers: divergence, curl, face/centre averages and bilinear sampling (Bridson 2015, ch. 2-3).

Positions are (x, y) in cells, y-up, with the box [0, W] x [0, H]. A MAC component stored
with an offset (ox, oy) has sample [j, i] at (i + ox, j + oy): u has (0, 0.5), v (0.5, 0),
cell-centred fields (0.5, 0.5), nodes (0, 0).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import DTypeLike


U_OFFSET = (0.0, 0.5)
V_OFFSET = (0.5, 0.0)
CENTRE_OFFSET = (0.5, 0.5)


def divergence(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cell divergence (H, W) of MAC velocity: du/dx + dv/dy with dx = 1."""
    return (u[:, 1:] - u[:, :-1]) + (v[1:, :] - v[:-1, :])


def relative_divergence(u: np.ndarray, v: np.ndarray) -> float:
    """max |div u| dx / max |u|: the projection's acceptance measure (0 for a zero field)."""
    scale = max(float(np.abs(u).max()), float(np.abs(v).max()))
    return float(np.abs(divergence(u, v)).max()) / scale if scale > 0 else 0.0


def curl_nodes(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vorticity dv/dx - du/dy (eq. 3.12) at the interior nodes, shape (H-1, W-1)."""
    return (v[1:-1, 1:] - v[1:-1, :-1]) - (u[1:, 1:-1] - u[:-1, 1:-1])


def curl_centres(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vorticity at cell centres (H, W): nodal curl (zero on the walls) averaged over each cell's 4 corners."""
    h, w = u.shape[0], v.shape[1]
    nodes = np.zeros((h + 1, w + 1), u.dtype)
    nodes[1:-1, 1:-1] = curl_nodes(u, v)
    return 0.25 * (nodes[:-1, :-1] + nodes[:-1, 1:] + nodes[1:, :-1] + nodes[1:, 1:])


def centred_velocity(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity at cell centres: each component averaged over its two faces, shapes (H, W)."""
    return 0.5 * (u[:, :-1] + u[:, 1:]), 0.5 * (v[:-1, :] + v[1:, :])


def centres_to_u_faces(f: np.ndarray) -> np.ndarray:
    """Average a cell field (H, W) to the interior vertical faces, shape (H, W-1) (= u[:, 1:-1])."""
    return 0.5 * (f[:, :-1] + f[:, 1:])


def centres_to_v_faces(f: np.ndarray) -> np.ndarray:
    """Average a cell field (H, W) to the interior horizontal faces, shape (H-1, W) (= v[1:-1, :])."""
    return 0.5 * (f[:-1, :] + f[1:, :])


def v_at_u_faces(v: np.ndarray) -> np.ndarray:
    """v averaged to the interior u faces (4 neighbours), shape (H, W-1)."""
    return 0.25 * (v[:-1, :-1] + v[:-1, 1:] + v[1:, :-1] + v[1:, 1:])


def u_at_v_faces(u: np.ndarray) -> np.ndarray:
    """u averaged to the interior v faces (4 neighbours), shape (H-1, W)."""
    return 0.25 * (u[:-1, :-1] + u[:-1, 1:] + u[1:, :-1] + u[1:, 1:])


def _stencil(f: np.ndarray, x: np.ndarray, y: np.ndarray, offset: tuple[float, float]):
    """The 4 bilinear stencil values of f at (x, y) and the fractional offsets (fx, fy); edges clamp."""
    h, w = f.shape
    gx = np.clip(x - offset[0], 0.0, w - 1)
    gy = np.clip(y - offset[1], 0.0, h - 1)
    i0 = gx.astype(np.intp)
    j0 = gy.astype(np.intp)
    fx = (gx - i0).astype(f.dtype, copy=False)
    fy = (gy - j0).astype(f.dtype, copy=False)
    di = (i0 < w - 1).astype(np.intp)  # 0 on the last column: the stencil repeats its edge (fx = 0 there)
    dj = (j0 < h - 1) * w
    idx = j0 * w + i0
    flat = f.ravel()
    return flat[idx], flat[idx + di], flat[idx + dj], flat[idx + dj + di], fx, fy


def bilinear(f: np.ndarray, x: np.ndarray, y: np.ndarray, offset: tuple[float, float]) -> np.ndarray:
    """Bilinear interpolation of a grid field at positions (x, y); samples beyond the grid clamp to its edge."""
    f00, f01, f10, f11, fx, fy = _stencil(f, x, y, offset)
    a = f00 + fx * (f01 - f00)
    b = f10 + fx * (f11 - f10)
    return a + fy * (b - a)


def bilinear_with_bounds(
    f: np.ndarray, x: np.ndarray, y: np.ndarray, offset: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`bilinear` plus the min and max of the 4 stencil values (for the Selle et al. 2008 limiter)."""
    f00, f01, f10, f11, fx, fy = _stencil(f, x, y, offset)
    a = f00 + fx * (f01 - f00)
    b = f10 + fx * (f11 - f10)
    lo = np.minimum(np.minimum(f00, f01), np.minimum(f10, f11))
    hi = np.maximum(np.maximum(f00, f01), np.maximum(f10, f11))
    return a + fy * (b - a), lo, hi


def sample_velocity(u: np.ndarray, v: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MAC velocity (u, v) at arbitrary positions, each component bilinear on its own faces."""
    return bilinear(u, x, y, U_OFFSET), bilinear(v, x, y, V_OFFSET)


def face_positions(
    height: int, width: int, offset: tuple[float, float], dtype: DTypeLike
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (x, y) of every sample of a grid of shape (height, width) with the given offset."""
    xs = (np.arange(width) + offset[0]).astype(dtype)
    ys = (np.arange(height) + offset[1]).astype(dtype)
    return np.broadcast_to(xs[None, :], (height, width)), np.broadcast_to(ys[:, None], (height, width))
