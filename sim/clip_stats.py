"""Measures of what a clip shows, used to check the dataset's content (benchmarks/bench_data.py, tests).

- `highband_fraction`: share of the velocity energy at wavelengths under 4 cells (grid-scale noise);
- `top_band_fraction`: share of the smoke mass in the top 15 % of the box (a layer under the lid);
- `smoke_speed`: density-weighted mean speed in box heights per 100 time units (does the smoke move).
"""

from __future__ import annotations

import numpy as np
import scipy.fft


def highband_fraction(u: np.ndarray, v: np.ndarray, wavelength: float = 4.0) -> float:
    """Fraction of the energy of (u, v) (H, W) at wavelengths < `wavelength` cells (DCT-II: lambda = 2N / k)."""
    h, w = u.shape
    ky = np.arange(h)[:, None] / (2.0 * h)  # cycles per cell
    kx = np.arange(w)[None, :] / (2.0 * w)
    high = np.hypot(ky, kx) > 1.0 / wavelength
    energy = sum(np.abs(scipy.fft.dctn(f.astype(np.float64), type=2, norm="ortho")) ** 2 for f in (u, v))
    total = float(energy.sum())
    return float(energy[high].sum()) / total if total > 0 else 0.0


def top_band_fraction(density_yup: np.ndarray, band: float = 0.15) -> float:
    """Smoke mass in the top `band` of the rows of a y-up density (H, W) / all smoke mass."""
    rho = np.maximum(density_yup.astype(np.float64), 0.0)
    total = float(rho.sum())
    rows = max(1, int(round(band * rho.shape[0])))
    return float(rho[-rows:].sum()) / total if total > 0 else 0.0


def smoke_speed(density: np.ndarray, uc: np.ndarray, vc: np.ndarray) -> float:
    """Density-weighted mean speed in box heights per 100 time units."""
    rho = np.maximum(density.astype(np.float64), 0.0)
    total = float(rho.sum())
    return float((rho * np.hypot(uc, vc)).sum()) / total * 100.0 / density.shape[0] if total > 0 else 0.0
