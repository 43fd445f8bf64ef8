"""Streamline sketch (Dissertation Alg. 4.2-4.3): RK4 streamlines from the k fastest cells, vectorised
over all seeds, rasterised anti-aliased with OpenCV.

Fields come in IMAGE layout (H, W), row 0 = top; `u` is rightward and `v` upward (physical),
so in pixel coordinates (x = column, y = row) a point moves by (u, -v). Pixel centres are at
integer coordinates (OpenCV's convention). Streamlines are integrated in arc length (the
unit tangent u/|u|, step `step` pixels) rather than in time: the curve is the same, the
point spacing is even, and slow regions do not stall the trace. A line stops at the walls
(leaving the pixel-centre hull [0, W-1] x [0, H-1]), where the speed falls below
`stagnation` x the field's max speed, or after `max_length` pixels in each direction.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _flow_sampler(u_img: np.ndarray, v_img: np.ndarray):
    """Bilinear sampler of the unit tangent and speed at pixel positions (n, 2) = (x, y)."""
    h, w = u_img.shape
    flow = np.stack([u_img, -v_img], axis=-1).astype(np.float64).reshape(h * w, 2)  # (H*W, 2) = (dx, dy)

    def sample(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.clip(p[:, 0], 0.0, w - 1)
        y = np.clip(p[:, 1], 0.0, h - 1)
        i0 = np.minimum(x.astype(np.intp), w - 2)
        j0 = np.minimum(y.astype(np.intp), h - 2)
        fx = (x - i0)[:, None]
        fy = (y - j0)[:, None]
        idx = j0 * w + i0
        a = flow[idx] + fx * (flow[idx + 1] - flow[idx])
        b = flow[idx + w] + fx * (flow[idx + w + 1] - flow[idx + w])
        f = a + fy * (b - a)  # (n, 2)
        speed = np.hypot(f[:, 0], f[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(speed[:, None] > 0, f / speed[:, None], 0.0)
        return t, speed

    return sample


def seed_points(u_img: np.ndarray, v_img: np.ndarray, k: int) -> np.ndarray:
    """Pixel centres (n <= k, 2) = (x, y) of the k fastest cells (Alg. 4.2 lines 1-6); motionless cells excluded."""
    speed = np.hypot(u_img, v_img).ravel()
    k = min(int(k), speed.size)
    if k <= 0:
        return np.zeros((0, 2))
    idx = np.argpartition(-speed, k - 1)[:k] if k < speed.size else np.arange(speed.size)
    idx = np.sort(idx[speed[idx] > 0])
    rows, cols = np.divmod(idx, u_img.shape[1])
    return np.stack([cols, rows], axis=1).astype(np.float64)


def _integrate(sample, seeds: np.ndarray, sign: float, step: float, n_steps: int, min_speed: float, shape):
    """RK4 (Alg. 4.3) from every seed at once; returns positions (n_steps+1, n, 2) with NaN after a stop."""
    h, w = shape
    n = seeds.shape[0]
    pts = np.full((n_steps + 1, n, 2), np.nan)
    pts[0] = seeds
    p = seeds.copy()
    alive = np.ones(n, bool)
    ds = sign * step
    for s in range(n_steps):
        k1, speed = sample(p)
        k2, _ = sample(p + 0.5 * ds * k1)
        k3, _ = sample(p + 0.5 * ds * k2)
        k4, _ = sample(p + ds * k3)
        q = p + (ds / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        inside = (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
        alive &= inside & (speed >= min_speed)
        if not alive.any():
            break
        p = np.where(alive[:, None], q, p)
        pts[s + 1, alive] = q[alive]
    return pts


def trace_streamlines(
    u_img: np.ndarray,
    v_img: np.ndarray,
    k: int = 200,
    step: float = 1.0,
    max_length: float | None = None,
    stagnation: float = 1e-3,
    backward: bool = True,
) -> list[np.ndarray]:
    """Streamlines (Alg. 4.2) as polylines (n_i, 2) = (x, y) in pixels of the input grid, image layout.

    `max_length` (pixels per direction) defaults to half the larger side. Each line is
    reverse(backward) + forward with the seed once (Alg. 4.2 line 12); lines shorter than 2
    points are dropped.
    """
    u_img = np.asarray(u_img, dtype=np.float64)
    v_img = np.asarray(v_img, dtype=np.float64)
    if u_img.ndim != 2 or u_img.shape != v_img.shape or min(u_img.shape) < 2:
        raise ValueError(
            f"trace_streamlines: expected u, v of one shape (H, W) with H, W >= 2, got {u_img.shape}, {v_img.shape}"
        )
    if not (np.isfinite(u_img).all() and np.isfinite(v_img).all()):
        raise ValueError("trace_streamlines: expected finite velocities, got NaN or Inf")
    if not step > 0:
        raise ValueError(f"trace_streamlines: expected step > 0, got {step!r}")
    h, w = u_img.shape
    max_length = 0.5 * max(h, w) if max_length is None else float(max_length)
    n_steps = max(int(math.ceil(max_length / step)), 1)
    seeds = seed_points(u_img, v_img, k)
    if seeds.shape[0] == 0:
        return []
    sample = _flow_sampler(u_img, v_img)
    min_speed = stagnation * float(np.hypot(u_img, v_img).max())
    fwd = _integrate(sample, seeds, 1.0, step, n_steps, min_speed, (h, w))
    bwd = _integrate(sample, seeds, -1.0, step, n_steps, min_speed, (h, w)) if backward else None
    lines = []
    for i in range(seeds.shape[0]):
        f = fwd[:, i][~np.isnan(fwd[:, i, 0])]
        if bwd is not None:
            b = bwd[1:, i][~np.isnan(bwd[1:, i, 0])]
            f = np.concatenate([b[::-1], f], axis=0)
        if f.shape[0] >= 2:
            lines.append(f)
    return lines


def rasterize_polylines(
    lines: list[np.ndarray], in_size: tuple[int, int], out_size: tuple[int, int], stroke: float = 1.0 / 128
) -> np.ndarray:
    """Draw polylines (pixel coords of an `in_size` grid) into a uint8 (H, W) canvas, 255 = stroke, LINE_AA.

    Stroke width = max(1, round(stroke * min(out H, out W))) pixels.
    """
    out_h, out_w = int(out_size[0]), int(out_size[1])
    if out_h < 1 or out_w < 1:
        raise ValueError(f"rasterize_polylines: expected a positive out_size, got {out_size}")
    canvas = np.zeros((out_h, out_w), np.uint8)
    if not lines:
        return canvas
    sx, sy = out_w / in_size[1], out_h / in_size[0]
    shift = 4  # sub-pixel bits
    pts = [
        np.round(((ln + 0.5) * (sx, sy) - 0.5) * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)  # (n, 1, 2)
        for ln in lines
    ]
    thickness = max(1, int(round(stroke * min(out_h, out_w))))
    cv2.polylines(canvas, pts, False, 255, thickness=thickness, lineType=cv2.LINE_AA, shift=shift)
    return canvas


def streamline_sketch(
    u_img: np.ndarray,
    v_img: np.ndarray,
    out_size: tuple[int, int] | None = None,
    k: int = 200,
    step: float = 1.0,
    max_length: float | None = None,
    stroke: float = 1.0 / 128,
    stagnation: float = 1e-3,
) -> np.ndarray:
    """The streamline sketch of one velocity frame: uint8 (H, W), 255 = stroke, 0 = background, image layout.

    `u_img`, `v_img` are image-layout (H, W) velocities (u rightward, v upward), e.g. from
    `frame_fields`; `out_size` defaults to (H, W).
    """
    u_img = np.asarray(u_img)
    out_size = tuple(u_img.shape) if out_size is None else out_size
    lines = trace_streamlines(u_img, v_img, k=k, step=step, max_length=max_length, stagnation=stagnation)
    return rasterize_polylines(lines, u_img.shape, out_size, stroke)
