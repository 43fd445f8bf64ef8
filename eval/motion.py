"""Motion adherence: dense optical flow of a video against the velocity implied by ψ, inside the smoke.

Flow between consecutive frames is measured with OpenCV (DIS, Kroeger et al. 2016, or Farnebäck
2003) as image-space displacement (dx, drow) in pixels per frame. The flow ψ implies comes from
`smoke_video.psi_image.image_flow_from_psi` (u = ∂ψ/∂y, v = -∂ψ/∂x, y up; ψ at the pixels' corner
nodes; for the simulator's ψ exactly its stored velocity), taken at ψ's own resolution and then
resized to the video's. Only directions are
compared directly (cosine similarity); magnitudes after a least-squares scale fit (the frame
rate that links ψ's time unit to frames is not known to the metric).
"""

from __future__ import annotations

import cv2
import numpy as np

from smoke_video.psi_image import image_flow_from_psi


FLOW_METHODS = ("dis", "farneback")


def to_gray_u8(video: np.ndarray) -> np.ndarray:
    """RGB (F, H, W, 3) in [0, 1] -> luminance (ITU-R 601) uint8 (F, H, W)."""
    luma = video[..., 0] * 0.299 + video[..., 1] * 0.587 + video[..., 2] * 0.114
    return np.clip(np.round(luma * 255.0), 0, 255).astype(np.uint8)


def optical_flow(gray: np.ndarray, method: str = "dis") -> np.ndarray:
    """Dense flow (F-1, H, W, 2) = (dx, drow) from frame t to t+1 of a uint8 video (F, H, W)."""
    if method not in FLOW_METHODS:
        raise ValueError(f"optical_flow: expected method in {FLOW_METHODS}, got {method!r}")
    if gray.ndim != 3 or gray.dtype != np.uint8 or gray.shape[0] < 2:
        raise ValueError(f"optical_flow: expected uint8 frames (F >= 2, H, W), got {gray.dtype} {gray.shape}")
    flows = []
    if method == "dis":
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        for a, b in zip(gray[:-1], gray[1:]):
            flows.append(dis.calc(a, b, None))
    else:
        for a, b in zip(gray[:-1], gray[1:]):
            flows.append(cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0))
    return np.stack(flows).astype(np.float32)  # (F-1, H, W, 2)


def smoke_mask(gray: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """Smoke region (F, H, W) bool: |I - background| > threshold, background = median of each frame's border pixels."""
    g = gray.astype(np.float32) / 255.0 if gray.dtype == np.uint8 else gray.astype(np.float32)
    border = np.concatenate([g[:, 0, :], g[:, -1, :], g[:, :, 0], g[:, :, -1]], axis=1)  # (F, 2H + 2W)
    background = np.median(border, axis=1)[:, None, None]
    return np.abs(g - background) > threshold


def _resize_to_video(fields: np.ndarray, height: int, width: int, caller: str) -> tuple[np.ndarray, float, float]:
    """Each field (h, w[, 2]) of `fields` (P, ...) bilinearly resized to (height, width), and the factors (ky, kx);
    the fields must have the video's aspect ratio."""
    h, w = fields.shape[1:3]
    ky, kx = height / h, width / w
    if abs(ky - kx) > 0.01 * max(ky, kx):
        raise ValueError(
            f"{caller}: expected psi with the video's aspect ratio, got psi {h}x{w} for video {height}x{width}"
        )
    out = np.stack([cv2.resize(f.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR) for f in fields])
    return out, ky, kx


def resample_flow(flow: np.ndarray, height: int, width: int) -> np.ndarray:
    """Flow (P, h, w, 2) in pixels bilinearly resized to (P, H, W, 2), values scaled by k = H/h (pixels get smaller)."""
    if flow.shape[1:3] == (height, width):
        return flow.astype(np.float32)
    out, ky, kx = _resize_to_video(flow, height, width, "resample_flow")
    return out * np.asarray([kx, ky], np.float32)


def psi_flow_for_pairs(psi: np.ndarray, n_frames: int, height: int, width: int) -> np.ndarray:
    """Image-space flow (F-1, H, W, 2) implied by ψ for each frame pair: ψ of 1 frame (broadcast), F-1 frames, or F frames (pair mean)."""
    p = psi.shape[0]
    if p == 1:
        psi = np.repeat(psi, n_frames - 1, axis=0)
    elif p == n_frames:
        psi = 0.5 * (psi[:-1] + psi[1:])
    elif p != n_frames - 1:
        raise ValueError(
            f"psi_flow_for_pairs: expected psi with 1, {n_frames - 1} or {n_frames} frames for a {n_frames}-frame video, got {p}"
        )
    return resample_flow(image_flow_from_psi(psi), height, width)  # (F-1, H, W, 2)


def motion_adherence(
    flow: np.ndarray, target: np.ndarray, mask: np.ndarray, min_speed_frac: float = 0.01
) -> dict[str, float]:
    """Cosine similarity and residual of the measured flow against ψ's flow inside the mask.

    flow, target: (T, H, W, 2); mask: (T, H, W). `motion_cosine` (↑) is averaged where |target|
    exceeds `min_speed_frac` of its maximum (elsewhere ψ implies no direction); zero measured flow
    counts as 0. `motion_residual` (↓) = ‖f − s g‖ / ‖f‖ with the least-squares scale
    s = Σf·g / Σg·g: the share of the measured motion ψ does not explain, in [0, 1] (1 when
    nothing moves: a frozen video explains nothing). `motion_epe` (diagnostic, px/frame) is the
    mean end-point error after the same fit; `motion_scale` is s.
    """
    if flow.shape != target.shape or flow.shape[:-1] != mask.shape:
        raise ValueError(
            f"motion_adherence: expected flow, target (T, H, W, 2) and mask (T, H, W), got {flow.shape}, {target.shape}, {mask.shape}"
        )
    f = flow[mask].astype(np.float64)  # (N, 2)
    g = target[mask].astype(np.float64)  # (N, 2)
    keys = ("motion_cosine", "motion_residual", "motion_epe", "motion_scale")
    nan = dict.fromkeys(keys, float("nan"))
    if len(f) == 0:
        return nan
    g_speed = np.linalg.norm(g, axis=1)
    f_speed = np.linalg.norm(f, axis=1)
    moving = g_speed > min_speed_frac * max(float(g_speed.max()), 1e-12)
    if not np.any(moving):
        return nan
    cos = np.sum(f[moving] * g[moving], axis=1) / (f_speed[moving] * g_speed[moving] + 1e-12)
    gg = float(np.sum(g * g))
    scale = float(np.sum(f * g)) / gg if gg > 0 else 0.0
    err = f - scale * g
    ff = float(np.sum(f * f))
    residual = min(float(np.sqrt(np.sum(err * err) / ff)), 1.0) if ff > 0 else 1.0
    epe = float(np.mean(np.linalg.norm(err, axis=1)))
    return {
        "motion_cosine": float(np.mean(cos)),
        "motion_residual": residual,
        "motion_epe": epe,
        "motion_scale": scale,
    }
