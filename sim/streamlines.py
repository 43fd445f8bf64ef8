"""Streamline sketch (Dissertation Alg. 4.2-4.3): RK4 streamlines from the k fastest cells, traced for all
seeds in one compiled (numba) loop, rasterised anti-aliased with OpenCV.

Fields come in IMAGE layout (H, W), row 0 = top; `u` is rightward and `v` upward (physical),
so in pixel coordinates (x = column, y = row) a point moves by (u, -v). Pixel centres are at
integer coordinates (OpenCV's convention). Streamlines are integrated in arc length (the
unit tangent u/|u|, step `step` pixels) rather than in time: the curve is the same, the
point spacing is even, and slow regions do not stall the trace. A line stops at the walls
(leaving the pixel-centre hull [0, W-1] x [0, H-1]), where the speed falls below
`stagnation` x the field's max speed, or after `max_length` pixels in each direction.

Seeds: Alg. 4.2 takes the k fastest cells. On a fine grid those cells form one blob and their
streamlines merge into a solid band, so seeds are the k fastest points of a lattice with
stride `seed_stride` (default min(H, W) // 64, i.e. the algorithm as on a 64^2 field);
`seed_stride=1` is the literal algorithm.

Strokes: thin anti-aliased OpenCV polylines (LINE_AA, sub-pixel coordinates), widened to the
stroke width by a morphological dilation with a disc; OpenCV's own thick AA lines cost ~10x more.
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np

from smoke_video.sim.kernels import use_threads


@numba.njit(inline="always")
def _tangent(fu, fv, x, y):
    """Bilinear flow (fu, fv) at pixel position (x, y) (clamped): unit tangent and speed."""
    h, w = fu.shape
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    i0 = int(x)
    j0 = int(y)
    tx = x - i0
    ty = y - j0
    i1 = i0 + 1 if i0 < w - 1 else i0
    j1 = j0 + 1 if j0 < h - 1 else j0
    a = fu[j0, i0] + tx * (fu[j0, i1] - fu[j0, i0])
    b = fu[j1, i0] + tx * (fu[j1, i1] - fu[j1, i0])
    gx = a + ty * (b - a)
    a = fv[j0, i0] + tx * (fv[j0, i1] - fv[j0, i0])
    b = fv[j1, i0] + tx * (fv[j1, i1] - fv[j1, i0])
    gy = a + ty * (b - a)
    speed = np.sqrt(gx * gx + gy * gy)
    if speed > 0.0:
        return gx / speed, gy / speed, speed
    return 0.0, 0.0, 0.0


@numba.njit(parallel=True, cache=True)
def _integrate(fu, fv, seeds, ds, n_steps, min_speed, pts, counts):
    """RK4 (Alg. 4.3) from every seed; pts (n, n_steps+1, 2) gets counts[s] points of seed s."""
    h, w = fu.shape
    for s in numba.prange(seeds.shape[0]):
        x = seeds[s, 0]
        y = seeds[s, 1]
        pts[s, 0, 0] = x
        pts[s, 0, 1] = y
        c = 1
        for _ in range(n_steps):
            k1x, k1y, speed = _tangent(fu, fv, x, y)
            if speed <= 0.0 or speed < min_speed:
                break
            k2x, k2y, _s = _tangent(fu, fv, x + 0.5 * ds * k1x, y + 0.5 * ds * k1y)
            k3x, k3y, _s = _tangent(fu, fv, x + 0.5 * ds * k2x, y + 0.5 * ds * k2y)
            k4x, k4y, _s = _tangent(fu, fv, x + ds * k3x, y + ds * k3y)
            qx = x + ds / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            qy = y + ds / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            if not (0.0 <= qx <= w - 1.0 and 0.0 <= qy <= h - 1.0):
                break
            x = qx
            y = qy
            pts[s, c, 0] = x
            pts[s, c, 1] = y
            c += 1
        counts[s] = c


def default_seed_stride(height: int, width: int) -> int:
    """Seed lattice stride: min(H, W) // 64, at least 1."""
    return max(1, min(height, width) // 64)


def seed_points(u_img: np.ndarray, v_img: np.ndarray, k: int, stride: int = 1) -> np.ndarray:
    """Pixel centres (n <= k, 2) = (x, y) of the k fastest cells of the stride lattice (Alg. 4.2 lines 1-6).

    Motionless cells are excluded; ties at the threshold are broken by position (row-major).
    """
    off = (stride - 1) // 2
    sub = np.hypot(u_img[off::stride, off::stride], v_img[off::stride, off::stride])  # (H', W') lattice speeds
    speed = sub.ravel()
    k = min(int(k), speed.size)
    if k <= 0:
        return np.zeros((0, 2))
    idx = np.argsort(-speed, kind="stable")[:k]
    idx = np.sort(idx[speed[idx] > 0])
    rows, cols = np.divmod(idx, sub.shape[1])
    return np.stack([off + stride * cols, off + stride * rows], axis=1).astype(np.float64)


def trace_streamlines(
    u_img: np.ndarray,
    v_img: np.ndarray,
    k: int = 200,
    step: float | None = None,
    max_length: float | None = None,
    stagnation: float = 1e-3,
    backward: bool = True,
    seed_stride: int | None = None,
) -> list[np.ndarray]:
    """Streamlines (Alg. 4.2) as polylines (n_i, 2) = (x, y) in pixels of the input grid, image layout.

    `step` (pixels of arc length) defaults to max(1, min(H, W) / 192): RK4 is accurate far beyond
    that on smooth fields, and 2-pixel segments at 384^2 look like 1-pixel ones once drawn.
    `max_length` (pixels per direction) defaults to half the larger side. Each line is
    reverse(backward) + forward with the seed once (Alg. 4.2 line 12); lines shorter than 2
    points are dropped.
    """
    u_img = np.ascontiguousarray(u_img, dtype=np.float32)
    v_img = np.ascontiguousarray(v_img, dtype=np.float32)
    if u_img.ndim != 2 or u_img.shape != v_img.shape or min(u_img.shape) < 2:
        raise ValueError(
            f"trace_streamlines: expected u, v of one shape (H, W) with H, W >= 2, got {u_img.shape}, {v_img.shape}"
        )
    if not (np.isfinite(u_img).all() and np.isfinite(v_img).all()):
        raise ValueError("trace_streamlines: expected finite velocities, got NaN or Inf")
    h, w = u_img.shape
    step = max(1.0, min(h, w) / 192) if step is None else step
    if not step > 0:
        raise ValueError(f"trace_streamlines: expected step > 0, got {step!r}")
    max_length = 0.5 * max(h, w) if max_length is None else float(max_length)
    n_steps = max(int(math.ceil(max_length / step)), 1)
    stride = default_seed_stride(h, w) if seed_stride is None else int(seed_stride)
    if stride < 1:
        raise ValueError(f"trace_streamlines: expected seed_stride >= 1, got {seed_stride!r}")
    seeds = seed_points(u_img, v_img, k, stride)
    if seeds.shape[0] == 0:
        return []
    fu = u_img
    fv = -v_img  # rows grow downward: drow/dt = -v
    min_speed = stagnation * math.sqrt(float((u_img * u_img + v_img * v_img).max()))
    n = seeds.shape[0]
    use_threads()
    fwd = np.empty((n, n_steps + 1, 2))  # (seed, point, xy)
    nf = np.empty(n, np.int64)
    _integrate(fu, fv, seeds, float(step), n_steps, min_speed, fwd, nf)
    if backward:
        bwd = np.empty((n, n_steps + 1, 2))
        nb = np.empty(n, np.int64)
        _integrate(fu, fv, seeds, -float(step), n_steps, min_speed, bwd, nb)
    lines = []
    for i in range(n):
        line = fwd[i, : nf[i]]
        if backward and nb[i] > 1:
            line = np.concatenate([bwd[i, nb[i] - 1 : 0 : -1], line], axis=0)
        if line.shape[0] >= 2:
            lines.append(line)
    return lines


def rasterize_polylines(
    lines: list[np.ndarray], in_size: tuple[int, int], out_size: tuple[int, int], stroke: float = 1.0 / 128
) -> np.ndarray:
    """Draw polylines (pixel coords of an `in_size` grid) into a uint8 (H, W) canvas, 255 = stroke, LINE_AA.

    Stroke width = max(1, round(stroke * min(out H, out W))) pixels: 1-pixel LINE_AA polylines
    dilated by a disc of that diameter.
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
    cv2.polylines(canvas, pts, False, 255, thickness=1, lineType=cv2.LINE_AA, shift=shift)
    width = max(1, int(round(stroke * min(out_h, out_w))))
    if width > 1:
        canvas = cv2.dilate(canvas, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (width, width)))
    return canvas


def streamline_sketch(
    u_img: np.ndarray,
    v_img: np.ndarray,
    out_size: tuple[int, int] | None = None,
    k: int = 200,
    step: float | None = None,
    max_length: float | None = None,
    stroke: float = 1.0 / 128,
    stagnation: float = 1e-3,
    seed_stride: int | None = None,
) -> np.ndarray:
    """The streamline sketch of one velocity frame: uint8 (H, W), 255 = stroke, 0 = background, image layout.

    `u_img`, `v_img` are image-layout (H, W) velocities (u rightward, v upward), e.g. from
    `frame_fields`; `out_size` defaults to (H, W). `k` seeds (Alg. 4.2), `step` and
    `max_length` in input pixels (see `trace_streamlines`), `stroke` = stroke width / min(out H, out W).
    """
    u_img = np.asarray(u_img)
    out_size = tuple(u_img.shape) if out_size is None else out_size
    lines = trace_streamlines(
        u_img, v_img, k=k, step=step, max_length=max_length, stagnation=stagnation, seed_stride=seed_stride
    )
    return rasterize_polylines(lines, u_img.shape, out_size, stroke)
