"""Physics checks of a generated smoke video: motion adherence to ψ, transport along ψ, temporal roughness.

Every metric ranks a simulated clip better than noise, shuffled frames and a frozen frame
(tests/eval/test_physics_ranking.py): metrics that only measure "how little changes" are
normalised by the video's own change, and "no motion" gets the metric's worst value.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smoke_video.eval.motion import motion_adherence, optical_flow, psi_flow_for_pairs, smoke_mask, to_gray_u8


@dataclass(frozen=True)
class PhysicsConfig:
    flow_method: str = "dis"  # OpenCV optical flow: "dis" (Kroeger et al. 2016) or "farneback"
    mask_threshold: float = 0.1  # smoke = |luminance - background| above this (luminance in [0, 1])
    min_speed_frac: float = 0.01  # cosine only where |ψ flow| > this fraction of its maximum


def temporal_roughness(series: np.ndarray) -> float:
    """mean |x[t+1] - 2 x[t] + x[t-1]| / mean |x[t+1] - x[t]| over time (axis 0) and space: 0 for steady change,
    about 1.7 for independent frames, 2 (the bound) when nothing changes at all (nothing to be smooth about)."""
    x = np.asarray(series, dtype=np.float64)
    if x.shape[0] < 3:
        return float("nan")
    d1 = float(np.abs(np.diff(x, axis=0)).mean())
    d2 = float(np.abs(np.diff(x, n=2, axis=0)).mean())
    return min(d2 / d1, 2.0) if d1 > 0 else 2.0


def flicker_metrics(gray: np.ndarray) -> dict[str, float]:
    """Temporal roughness (↓) of every pixel (`flicker_hf`) and of the mean intensity (`flicker_total_hf`).

    Both compare the second time difference with the first, so they measure flicker relative to
    the video's own change: a smoothly moving video scores low, noise or shuffled frames ~1.7,
    and a frozen video 2 (no motion is not a physical smoke video either).
    """
    g = gray.astype(np.float64) / 255.0 if gray.dtype == np.uint8 else gray.astype(np.float64)
    return {"flicker_hf": temporal_roughness(g), "flicker_total_hf": temporal_roughness(g.mean(axis=(1, 2)))}


def _warp_residual(g: np.ndarray, target: np.ndarray, scale: float, mask: np.ndarray, grid) -> float:
    """sum over pairs of min_a |I[t+1] - a warp_s(I[t])| (L2, inside the mask); warp_s = backward warp by s * target.

    The per-pair gain a (least squares) absorbs uniform fading or brightening, which is not transport.
    """
    yy, xx = grid
    total = 0.0
    for t in range(g.shape[0] - 1):
        if scale == 0.0:
            pred = g[t]
        else:
            fx, fy = scale * target[t, ..., 0], scale * target[t, ..., 1]
            pred = cv2.remap(g[t], xx - fx, yy - fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        m = mask[t]
        p, q = pred[m].astype(np.float64), g[t + 1][m].astype(np.float64)
        pp = float(p @ p)
        a = float(p @ q) / pp if pp > 0 else 0.0
        total += float(np.sum((q - a * p) ** 2))
    return total


def transport_residual(
    gray: np.ndarray, target: np.ndarray, mask: np.ndarray, max_shift: float = 3.0, blur: float = 1.0
) -> float:
    """How much of the frame-to-frame change transport along ψ does NOT explain (↓; 1 = no better than no motion).

    Frames are blurred (Gaussian, `blur` px, so interpolation does not smooth noise into a gain)
    and frame t is carried by s times the flow ψ implies (target (T, H, W, 2), px per unit of ψ's
    time) with a backward bilinear warp, times a per-pair least-squares gain (fading is not
    transport). Result: sqrt(min over s of the squared residual against frame t+1 / the same with
    s = 0) inside the mask (T, H, W), s on a grid of 33 values up to `max_shift` px of largest
    displacement either way (the frame rate linking ψ's time to frames is unknown). Smoke carried
    the way ψ says scores well below 1 (simulated 64^2 clips: 0.25-0.6); noise, shuffled frames
    and a frozen video (nothing to explain: 1) score ~1. Replaces the divergence of the measured
    optical flow, which ranks smoke wrongly: the apparent motion of a smoke render is
    compressible (emission, decay, spreading fronts seen as normal flow), measured |div| / |curl|
    2.3-4.4 for simulated 64^2 clips against 1.0 for noise.
    """
    g = gray.astype(np.float32) / 255.0 if gray.dtype == np.uint8 else gray.astype(np.float32)
    g = np.stack([cv2.GaussianBlur(f, (0, 0), blur) for f in g]) if blur > 0 else g  # (F, H, W)
    h, w = g.shape[1:]
    grid = np.mgrid[0:h, 0:w].astype(np.float32)
    peak = float(np.abs(target).max())
    still = _warp_residual(g, target, 0.0, mask, grid)
    if still <= 0 or peak <= 0:
        return 1.0
    best = 1.0
    for s in np.linspace(-max_shift / peak, max_shift / peak, 33):
        best = min(best, _warp_residual(g, target, float(s), mask, grid) / still)
    return float(np.sqrt(best))


def video_physics(
    video: np.ndarray, psi: np.ndarray | None, config: PhysicsConfig = PhysicsConfig()
) -> dict[str, float]:
    """All physics metrics of one RGB video (F, H, W, 3) in [0, 1]; motion adherence and transport only with ψ (P, h, w)."""
    if video.ndim != 4 or video.shape[0] < 2:
        raise ValueError(f"video_physics: expected (F >= 2, H, W, 3) frames, got shape {video.shape}")
    gray = to_gray_u8(video)  # (F, H, W)
    mask = smoke_mask(gray, config.mask_threshold)  # (F, H, W)
    flow = optical_flow(gray, config.flow_method)  # (F-1, H, W, 2)
    out = flicker_metrics(gray)
    out["smoke_fraction"] = float(mask.mean())
    if psi is not None:
        target = psi_flow_for_pairs(psi, video.shape[0], video.shape[1], video.shape[2])
        pair_mask = mask[:-1] | mask[1:]  # smoke in either frame of a pair
        out.update(motion_adherence(flow, target, mask[:-1], config.min_speed_frac))
        out["transport_residual"] = transport_residual(gray, target, pair_mask)
    return out
