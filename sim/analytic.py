"""Analytic and random initial flows on the MAC grid (y-up, dx = 1): Taylor-Green vortex (Taylor & Green 1937)."""

from __future__ import annotations

import numpy as np
from numpy.typing import DTypeLike


def taylor_green_psi(n: int, amp: float) -> np.ndarray:
    """Nodal psi (n+1, n+1) of u = A sin(pi x/n) cos(pi y/n), v = -A cos(pi x/n) sin(pi y/n)."""
    x = np.arange(n + 1)
    return (amp * n / np.pi) * np.sin(np.pi * x[:, None] / n) * np.sin(np.pi * x[None, :] / n)


def taylor_green_faces(n: int, amp: float, dtype: DTypeLike = np.float32) -> tuple[np.ndarray, np.ndarray]:
    """The Taylor-Green vortex sampled point-wise at the MAC faces (not discretely divergence-free)."""
    xu, yu = np.arange(n + 1)[None, :], (np.arange(n) + 0.5)[:, None]
    u = amp * np.sin(np.pi * xu / n) * np.cos(np.pi * yu / n)
    xv, yv = (np.arange(n) + 0.5)[None, :], np.arange(n + 1)[:, None]
    v = -amp * np.cos(np.pi * xv / n) * np.sin(np.pi * yv / n)
    return u.astype(dtype), v.astype(dtype)


def random_velocity(
    rng: np.random.Generator, h: int, w: int, dtype: DTypeLike = np.float32
) -> tuple[np.ndarray, np.ndarray]:
    """White-noise MAC velocity with zero wall faces."""
    u = rng.standard_normal((h, w + 1)).astype(dtype)
    v = rng.standard_normal((h + 1, w)).astype(dtype)
    u[:, [0, -1]] = 0
    v[[0, -1], :] = 0
    return u, v
