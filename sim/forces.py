"""External forces on MAC faces: buoyancy, jet wind, Perlin noise field, vorticity confinement.

Every function returns accelerations on the interior faces: (fu (H, W-1), fv (H-1, W)), the
same slices as u[:, 1:-1] and v[1:-1, :]. A spatially uniform force in a closed box is a pure
gradient and the projection removes it exactly; hence wind is a spatially varying jet and/or
density-weighted (it acts where the smoke is).
"""

from __future__ import annotations

import math

import numpy as np

from smoke_video.sim.grid import centres_to_u_faces, centres_to_v_faces, curl_centres
from smoke_video.sim.noise import perlin
from smoke_video.sim.params import SimParams


def buoyancy_force(density: np.ndarray, buoyancy: float) -> np.ndarray:
    """Density-driven buoyancy f = buoyancy * rho * y_hat (Dissertation Sec. 3.1), on the v faces (H-1, W)."""
    return (buoyancy * centres_to_v_faces(density)).astype(density.dtype, copy=False)


def jet_profile(height: int, width: int, angle: float, width_frac: float, offset_frac: float) -> np.ndarray:
    """Gaussian band exp(-(d / sigma)^2) around the line through the box centre (+ offset) along `angle`, (H, W)."""
    scale = min(height, width)
    x = np.arange(width) + 0.5 - 0.5 * width
    y = np.arange(height) + 0.5 - 0.5 * height
    nx, ny = -math.sin(angle), math.cos(angle)  # unit normal of the jet axis
    d = nx * x[None, :] + ny * y[:, None] - offset_frac * scale  # (H, W) signed distance from the axis
    return np.exp(-((d / (width_frac * scale)) ** 2))


def static_force(params: SimParams) -> tuple[np.ndarray, np.ndarray]:
    """Time-independent forcing of a scene: the jet plus (family "noise") a Perlin force field, on the faces."""
    h, w = params.height, params.width
    prof = jet_profile(h, w, params.wind_angle, params.wind_width, params.wind_offset)
    fx = params.wind_strength * math.cos(params.wind_angle) * prof
    fy = params.wind_strength * math.sin(params.wind_angle) * prof
    if params.noise_strength != 0.0:
        rng = np.random.default_rng(params.noise_seed)
        period = params.noise_scale * min(h, w)
        fx = fx + params.noise_strength * perlin(h, w, period, rng, params.noise_octaves)
        fy = fy + params.noise_strength * perlin(h, w, period, rng, params.noise_octaves)
    dtype = np.dtype(params.dtype)
    return centres_to_u_faces(fx).astype(dtype), centres_to_v_faces(fy).astype(dtype)


def density_wind_force(density: np.ndarray, params: SimParams) -> tuple[np.ndarray, np.ndarray]:
    """Wind acting where the smoke is: wind_density_weight * wind_strength * rho * direction, on the faces."""
    a = params.wind_density_weight * params.wind_strength
    ax, ay = a * math.cos(params.wind_angle), a * math.sin(params.wind_angle)
    return (ax * centres_to_u_faces(density)).astype(density.dtype, copy=False), (
        ay * centres_to_v_faces(density)
    ).astype(density.dtype, copy=False)


def vorticity_confinement(u: np.ndarray, v: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Vorticity confinement f = eps h (N_y w, -N_x w), N = grad|w| / |grad|w|| (Fedkiw et al. 2001; eq. 3.13)."""
    w = curl_centres(u, v)
    mag = np.abs(w)
    gy, gx = np.gradient(mag)
    norm = np.sqrt(gx * gx + gy * gy) + 1e-6 * (float(mag.max()) + 1e-30)
    fx = eps * (gy / norm) * w
    fy = -eps * (gx / norm) * w
    return centres_to_u_faces(fx).astype(u.dtype, copy=False), centres_to_v_faces(fy).astype(v.dtype, copy=False)
