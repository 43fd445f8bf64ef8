"""Streamline sketch (Dissertation Alg. 4.2-4.3): RK4 streamlines from the k fastest cells, kept
apart like a sketch's strokes (Jobard & Lefer 1997), traced in one compiled (numba) loop,
rasterised anti-aliased with OpenCV.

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
`seed_stride=1` is the literal algorithm. Even so, 200 full-length lines from one fast region
overlap into a filled blob (~40-50 % of the pixels), nothing like a sketch; so lines are kept
`separation` apart: fastest seed first, a seed near an earlier line is skipped, and a line
stops when it runs into another (or closes on itself). `separation=0` is Alg. 4.2 as written.

Strokes: thin anti-aliased OpenCV polylines (LINE_AA, sub-pixel coordinates), widened to the
stroke width by a morphological dilation with a disc; OpenCV's own thick AA lines cost ~10x more.
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np


@numba.njit(inline="always")
def _tangent(fu, fv, x, y):
    """Bilinear flow (fu, fv) at pixel position (x, y) (clamped): unit tangent and speed."""
    # Its own bilinear stencil rather than `kernels._bilinear`: numba's disk cache (cache=True) does
    # not notice changes to functions inlined from another file, so sharing would risk stale code.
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


@numba.njit(cache=True)
def _near_other(cell_line, cell_idx, cell_x, cell_y, x, y, cs, radius, line, idx, min_gap):
    """True if a recorded point of another line (or of `line`, more than `min_gap` points back) is within `radius`."""
    gh, gw = cell_line.shape
    ci = int(x / cs)
    cj = int(y / cs)
    reach = int(math.ceil(radius / cs))
    r2 = radius * radius
    for j in range(max(cj - reach, 0), min(cj + reach + 1, gh)):
        for i in range(max(ci - reach, 0), min(ci + reach + 1, gw)):
            other = cell_line[j, i]
            if other < 0:
                continue
            if other == line and abs(cell_idx[j, i] - idx) <= min_gap:
                continue
            dx = cell_x[j, i] - x
            dy = cell_y[j, i] - y
            if dx * dx + dy * dy < r2:
                return True
    return False


@numba.njit(cache=True)
def _trace_one(fu, fv, x, y, ds, n_steps, min_speed, d_test, min_gap, line, sign, cells, cs, out):
    """RK4 (Alg. 4.3) from (x, y) in direction `sign`; writes points to `out`, returns their count.

    Stops at the walls, below `min_speed`, after `n_steps`, or within `d_test` of another line
    (or of itself, `min_gap` points back: a closed orbit), Jobard & Lefer 1997. Records each
    point in `cells` (line, index, x, y per coarse cell) as it goes.
    """
    h, w = fu.shape
    cell_line, cell_idx, cell_x, cell_y = cells
    c = 0
    for n in range(n_steps):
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
        idx = sign * (n + 1)
        if d_test > 0.0 and _near_other(cell_line, cell_idx, cell_x, cell_y, qx, qy, cs, d_test, line, idx, min_gap):
            break
        x = qx
        y = qy
        out[c, 0] = x
        out[c, 1] = y
        c += 1
        if d_test > 0.0:
            j = int(y / cs)
            i = int(x / cs)
            cell_line[j, i] = line
            cell_idx[j, i] = idx
            cell_x[j, i] = x
            cell_y[j, i] = y
    return c


@numba.njit(cache=True)
def _trace_all(fu, fv, seeds, ds, n_steps, min_speed, d_sep, d_test, backward, pts, counts):
    """Streamlines from the seeds in order; a seed within `d_sep` of an earlier line is skipped.

    pts (n, 2 n_steps + 1, 2) gets counts[s] points of seed s (backward part reversed, then the
    seed, then the forward part); counts[s] = 0 for a skipped seed.
    """
    h, w = fu.shape
    cs = max(d_test, 1.0)  # coarse cell size of the occupancy grid
    gh = int(h / cs) + 1
    gw = int(w / cs) + 1
    cells = (
        np.full((gh, gw), -1, np.int64),
        np.zeros((gh, gw), np.int64),
        np.zeros((gh, gw)),
        np.zeros((gh, gw)),
    )
    min_gap = int(math.ceil(3.0 * d_sep / abs(ds))) + 1
    fwd = np.empty((n_steps, 2))
    bwd = np.empty((n_steps, 2))
    for s in range(seeds.shape[0]):
        x0 = seeds[s, 0]
        y0 = seeds[s, 1]
        counts[s] = 0
        if d_sep > 0.0 and _near_other(cells[0], cells[1], cells[2], cells[3], x0, y0, cs, d_sep, -2, 0, 0):
            continue
        nb = 0
        if backward:
            nb = _trace_one(fu, fv, x0, y0, -ds, n_steps, min_speed, d_test, min_gap, s, -1, cells, cs, bwd)
        nf = _trace_one(fu, fv, x0, y0, ds, n_steps, min_speed, d_test, min_gap, s, 1, cells, cs, fwd)
        c = 0
        for i in range(nb - 1, -1, -1):
            pts[s, c, 0] = bwd[i, 0]
            pts[s, c, 1] = bwd[i, 1]
            c += 1
        pts[s, c, 0] = x0
        pts[s, c, 1] = y0
        c += 1
        for i in range(nf):
            pts[s, c, 0] = fwd[i, 0]
            pts[s, c, 1] = fwd[i, 1]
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
    separation: float = 1.0 / 32,
) -> list[np.ndarray]:
    """Streamlines (Alg. 4.2) as polylines (n_i, 2) = (x, y) in pixels of the input grid, image layout.

    `step` (pixels of arc length) defaults to max(1, min(H, W) / 192): RK4 is accurate far beyond
    that on smooth fields, and 2-pixel segments at 384^2 look like 1-pixel ones once drawn.
    `max_length` (pixels per direction) defaults to half the larger side. Each line is
    reverse(backward) + forward with the seed once (Alg. 4.2 line 12); lines shorter than 2
    points are dropped.

    `separation` (fraction of min(H, W)) keeps strokes apart, as a sketch's are (Jobard & Lefer
    1997): seeds are taken fastest first, a seed closer than d_sep = separation x min(H, W) to an
    earlier line is skipped, and a line stops within d_sep / 2 of another line or of its own
    earlier part (a closed orbit). `separation=0` traces every seed to the end (Alg. 4.2 as written).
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
    if not separation >= 0:
        raise ValueError(f"trace_streamlines: expected separation >= 0, got {separation!r}")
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
    d_sep = separation * min(h, w)
    pts = np.empty((seeds.shape[0], 2 * n_steps + 1, 2))  # (seed, point, xy)
    counts = np.empty(seeds.shape[0], np.int64)
    _trace_all(fu, fv, seeds, float(step), n_steps, min_speed, d_sep, 0.5 * d_sep, backward, pts, counts)
    return [pts[i, : counts[i]].copy() for i in range(seeds.shape[0]) if counts[i] >= 2]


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
    separation: float = 1.0 / 32,
) -> np.ndarray:
    """The streamline sketch of one velocity frame: uint8 (H, W), 255 = stroke, 0 = background, image layout.

    `u_img`, `v_img` are image-layout (H, W) velocities (u rightward, v upward), e.g. from
    `frame_fields`; `out_size` defaults to (H, W). `k` seeds (Alg. 4.2), `step` and
    `max_length` in input pixels, `separation` as a fraction of min(H, W) (see `trace_streamlines`),
    `stroke` = stroke width / min(out H, out W).
    """
    u_img = np.asarray(u_img)
    out_size = tuple(u_img.shape) if out_size is None else out_size
    lines = trace_streamlines(
        u_img,
        v_img,
        k=k,
        step=step,
        max_length=max_length,
        stagnation=stagnation,
        seed_stride=seed_stride,
        separation=separation,
    )
    return rasterize_polylines(lines, u_img.shape, out_size, stroke)
