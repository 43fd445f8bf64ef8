"""Perlin gradient noise on a grid (Perlin 2002, "Improving Noise": quintic fade, random gradients)."""

from __future__ import annotations

import math

import numpy as np


def _fade(t: np.ndarray) -> np.ndarray:
    """Perlin's quintic fade 6t^5 - 15t^4 + 10t^3."""
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def perlin_octave(height: int, width: int, period: float, rng: np.random.Generator) -> np.ndarray:
    """One octave of 2D Perlin noise at the cell centres, lattice period `period` cells, shape (H, W)."""
    nx = int(math.ceil(width / period)) + 2
    ny = int(math.ceil(height / period)) + 2
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(ny, nx))
    gx, gy = np.cos(angle), np.sin(angle)
    x = (np.arange(width) + 0.5) / period
    y = (np.arange(height) + 0.5) / period
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    tx = (x - x0)[None, :]  # (1, W)
    ty = (y - y0)[:, None]  # (H, 1)
    i0, j0 = x0[None, :], y0[:, None]

    def corner(dj: int, di: int) -> np.ndarray:
        return gx[j0 + dj, i0 + di] * (tx - di) + gy[j0 + dj, i0 + di] * (ty - dj)

    sx, sy = _fade(tx), _fade(ty)
    bottom = corner(0, 0) + sx * (corner(0, 1) - corner(0, 0))
    top = corner(1, 0) + sx * (corner(1, 1) - corner(1, 0))
    return bottom + sy * (top - bottom)


def perlin(height: int, width: int, period: float, rng: np.random.Generator, octaves: int = 1) -> np.ndarray:
    """Fractal Perlin noise (octaves halve period and amplitude), normalised to max |n| = 1, float64 (H, W)."""
    total = np.zeros((height, width))
    amp = 1.0
    for k in range(octaves):
        total += amp * perlin_octave(height, width, max(period / 2**k, 2.0), rng)
        amp *= 0.5
    peak = float(np.abs(total).max())
    return total / peak if peak > 0 else total
