"""Disc smoke sources (Dissertation Alg. 4.1 lines 4-7): coverage masks, emission and automatic placement."""

from __future__ import annotations

import numpy as np


def disc_coverage(height: int, width: int, sources: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """Anti-aliased coverage in [0, 1] of the union of discs (x, y, r) (cells, y-up), float64 (H, W)."""
    x = np.arange(width) + 0.5
    y = np.arange(height) + 0.5
    cover = np.zeros((height, width))
    for sx, sy, r in sources:
        d = np.sqrt((x[None, :] - sx) ** 2 + (y[:, None] - sy) ** 2)  # (H, W)
        cover = np.maximum(cover, np.clip(r + 0.5 - d, 0.0, 1.0))
    return cover


def emit(density: np.ndarray, coverage: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """rho += rate * dt * coverage (Alg. 4.1 line 6); returns a new array."""
    return density + (rate * dt) * coverage.astype(density.dtype, copy=False)


def dissipate(density: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """Smoke decay rho *= 1 - rate * dt (a sink everywhere, as in Mantaflow/PhiFlow's density dissipation)."""
    return density * density.dtype.type(1.0 - rate * dt)


def place_sources(
    speed: np.ndarray,
    rng: np.random.Generator,
    n: int,
    radius: float,
    solid: np.ndarray | None = None,
    top_fraction: float = 0.05,
    max_height: float = 1.0,
) -> tuple[tuple[float, float, float], ...]:
    """Pick `n` disc centres among the fastest `top_fraction` of cells (speed (H, W), y-up), discs kept inside the box.

    Only cells with centre y <= `max_height` * H are admissible (1 = anywhere), so that a source
    is not placed right under the lid, where buoyant smoke has nowhere to go.

    Centres are drawn at random from the candidate cells, each at least 2r from the others when
    possible; with no motion at all (speed == 0) every admissible cell is a candidate. Centres
    keep a distance r from the walls (less on grids too small for that).
    """
    h, w = speed.shape
    margin = min(int(np.ceil(radius)), (min(h, w) - 1) // 2)  # on tiny grids the disc may touch a wall
    ok = np.zeros((h, w), bool)
    ok[margin : h - margin, margin : w - margin] = True
    ok[np.arange(h) + 0.5 > max_height * h] = False
    if solid is not None:
        ok &= ~solid
    if not ok.any():
        raise ValueError(f"place_sources: expected at least one fluid cell away from the walls in a {h}x{w} grid")
    vals = np.where(ok, speed, -np.inf).ravel()
    n_cand = max(int(top_fraction * ok.sum()), n, 1)
    cand = np.argpartition(-vals, min(n_cand, vals.size - 1))[:n_cand]
    cand = cand[np.isfinite(vals[cand])]
    rng.shuffle(cand)
    chosen: list[tuple[float, float, float]] = []
    for idx in cand:
        j, i = divmod(int(idx), w)
        cx, cy = i + 0.5, j + 0.5
        if all((cx - px) ** 2 + (cy - py) ** 2 >= (2 * radius) ** 2 for px, py, _ in chosen):
            chosen.append((cx, cy, float(radius)))
        if len(chosen) == n:
            break
    for idx in cand:  # not enough well-separated candidates: allow overlaps
        if len(chosen) == n:
            break
        j, i = divmod(int(idx), w)
        chosen.append((i + 0.5, j + 0.5, float(radius)))
    return tuple(chosen)
