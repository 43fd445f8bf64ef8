"""Physics checks of a generated smoke video: divergence of its measured flow, flicker, and motion adherence to ψ."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoke_video.eval.motion import motion_adherence, optical_flow, psi_flow_for_pairs, smoke_mask, to_gray_u8


@dataclass(frozen=True)
class PhysicsConfig:
    flow_method: str = "dis"  # OpenCV optical flow: "dis" (Kroeger et al. 2016) or "farneback"
    mask_threshold: float = 0.1  # smoke = |luminance - background| above this (luminance in [0, 1])
    min_speed_frac: float = 0.01  # cosine only where |ψ flow| > this fraction of its maximum


def flow_divergence(flow: np.ndarray) -> np.ndarray:
    """Divergence ∂fx/∂col + ∂frow/∂row (T, H, W) of an image-space flow (T, H, W, 2), central differences (1/frame)."""
    return np.gradient(flow[..., 0], axis=-1) + np.gradient(flow[..., 1], axis=-2)


def divergence_metrics(flow: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Mean |div f| in the mask, and its ratio to the mean Frobenius norm of ∇f (0 = incompressible, √2 = pure expansion)."""
    div = np.abs(flow_divergence(flow))[mask]
    grads = [np.gradient(flow[..., c], axis=a) for c in (0, 1) for a in (-1, -2)]
    frob = np.sqrt(sum(g**2 for g in grads))[mask]
    if div.size == 0:
        return {"div_abs": float("nan"), "div_ratio": float("nan")}
    mean_frob = float(frob.mean())
    return {
        "div_abs": float(div.mean()),
        "div_ratio": float(div.mean()) / mean_frob if mean_frob > 0 else float("nan"),
    }


def flicker_metrics(gray: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Frame-to-frame change (luminance in [0, 1]): of background pixels, of the mean intensity, and its second difference."""
    g = gray.astype(np.float64) / 255.0 if gray.dtype == np.uint8 else gray.astype(np.float64)
    bg = ~mask[:-1] & ~mask[1:]  # (F-1, H, W) background in both frames
    step = np.abs(g[1:] - g[:-1])
    flicker_bg = float(step[bg].mean()) if np.any(bg) else float("nan")
    total = g.mean(axis=(1, 2))  # (F,)
    d1 = np.abs(np.diff(total))
    d2 = np.abs(np.diff(total, n=2))
    return {
        "flicker_bg": flicker_bg,
        "flicker_total": float(d1.mean()),
        "flicker_total_hf": float(d2.mean()) if d2.size else float("nan"),
    }


def video_physics(
    video: np.ndarray, psi: np.ndarray | None, config: PhysicsConfig = PhysicsConfig()
) -> dict[str, float]:
    """All physics metrics of one RGB video (F, H, W, 3) in [0, 1]; motion adherence only when ψ (P, h, w) is given."""
    if video.ndim != 4 or video.shape[0] < 2:
        raise ValueError(f"video_physics: expected (F >= 2, H, W, 3) frames, got shape {video.shape}")
    gray = to_gray_u8(video)  # (F, H, W)
    mask = smoke_mask(gray, config.mask_threshold)  # (F, H, W)
    flow = optical_flow(gray, config.flow_method)  # (F-1, H, W, 2)
    out = {**divergence_metrics(flow, mask[:-1]), **flicker_metrics(gray, mask)}
    out["smoke_fraction"] = float(mask.mean())
    if psi is not None:
        target = psi_flow_for_pairs(psi, video.shape[0], video.shape[1], video.shape[2])
        out.update(motion_adherence(flow, target, mask[:-1], config.min_speed_frac))
    return out
