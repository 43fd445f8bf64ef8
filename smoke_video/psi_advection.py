"""Carry a frame along the flow a stream function implies: the ψ-advected first-frame guide of the video model.

The smoke a frame shows is passively transported by the velocity ψ implies (u = ∂ψ/∂y, v = −∂ψ/∂x). Tracing each
pixel's characteristic backwards through that steady flow and sampling the first frame there (semi-Lagrangian
advection, Stam 1999; one sample per output frame, so the frame is not blurred once per step) gives frame f of a
video in which the first frame's content moves exactly as ψ says. `UNetMotionControlModel` can take these frames
(VAE-encoded) in its first-frame channels instead of the first frame repeated (`first_frame_guide="advected"`):
ψ then reaches the video model both through the OMCM (MotionCtrl, Dissertation §7.1.3) and as where the content
should be in each frame. The flow is steady (ψ of one frame); where it leaves the image, the border is repeated.

Units: `image_flow_from_psi` gives cells per unit of ψ's time; `frames_per_unit` converts that to pixels per video
frame (for the `cpu` data, measured on ground-truth clips: see `measure_frames_per_unit`).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from smoke_video.psi_image import image_flow_from_psi


def flow_from_psi(psi: torch.Tensor | np.ndarray) -> torch.Tensor:
    """ψ (B, H, W) (physical, image layout) -> image-space flow (B, H, W, 2) = (dx, drow) per unit time, float32."""
    psi = psi.detach().cpu().numpy() if isinstance(psi, torch.Tensor) else np.asarray(psi)
    if psi.ndim != 3 or not np.all(np.isfinite(psi)):
        raise ValueError(f"flow_from_psi: expected a finite ψ (B, H, W), got shape {psi.shape}")
    return torch.from_numpy(image_flow_from_psi(psi.astype(np.float32)))


def _to_grid(positions: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel positions (B, H, W, 2) = (x, row) -> `grid_sample`'s normalised coordinates (align_corners=False)."""
    scale = torch.tensor([2.0 / width, 2.0 / height], dtype=positions.dtype, device=positions.device)
    return (positions + 0.5) * scale - 1.0


def trace_back(flow: torch.Tensor, num_frames: int, substeps: int = 1) -> torch.Tensor:
    """Positions (B, F, H, W, 2) = (x, row) from which each pixel's content came f frames earlier in a steady `flow`.

    flow (B, H, W, 2): pixels per frame (dx, drow). `substeps` Euler steps per frame backwards, the flow sampled
    bilinearly at the traced point (border repeated); frame 0 is the grid itself. Shared by `advect_image` and the
    warped noise (`pipelines.latents.warped_video_noise`).
    """
    if flow.ndim != 4 or flow.shape[-1] != 2:
        raise ValueError(f"trace_back: expected a flow (B, H, W, 2), got {tuple(flow.shape)}")
    if num_frames < 1 or substeps < 1:
        raise ValueError(f"trace_back: expected num_frames >= 1 and substeps >= 1, got {num_frames}, {substeps}")
    batch, height, width, _ = flow.shape
    step_channels = (flow.float() / substeps).permute(0, 3, 1, 2)  # (B, 2, H, W): to sample the flow at traced points
    rows, cols = torch.meshgrid(
        torch.arange(height, dtype=torch.float32, device=flow.device),
        torch.arange(width, dtype=torch.float32, device=flow.device),
        indexing="ij",
    )
    position = torch.stack([cols, rows], dim=-1).expand(batch, -1, -1, -1).clone()  # (B, H, W, 2)
    positions = [position]
    for _ in range(1, num_frames):
        for _ in range(substeps):
            local = F.grid_sample(
                step_channels,
                _to_grid(position, height, width),
                mode="bilinear",
                padding_mode="border",
                align_corners=False,
            )  # (B, 2, H, W): the flow where each traced point is
            position = position - local.permute(0, 2, 3, 1)
        positions.append(position)
    return torch.stack(positions, dim=1)


def advect_image(
    image: torch.Tensor, flow: torch.Tensor, num_frames: int, frames_per_unit: float = 1.0, substeps: int = 2
) -> torch.Tensor:
    """Frames (B, C, F, H, W) of `image` (B, C, H, W) carried along `flow` (B, H, W, 2) in cells per unit time.

    Frame 0 is `image` itself; frame f samples `image` (bilinear, border repeated) at the point whose path through
    the steady flow reaches each pixel after f frames (`trace_back`, `substeps` Euler steps per frame). A frame
    moves `frames_per_unit` x flow pixels; 0 gives the image repeated (no motion).
    """
    if image.ndim != 4:
        raise ValueError(f"advect_image: expected an image (B, C, H, W), got {tuple(image.shape)}")
    batch, _, height, width = image.shape
    if tuple(flow.shape) != (batch, height, width, 2):
        raise ValueError(f"advect_image: expected flow {(batch, height, width, 2)}, got {tuple(flow.shape)}")
    if not np.isfinite(frames_per_unit):
        raise ValueError(f"advect_image: expected a finite frames_per_unit, got {frames_per_unit}")
    image = image.float()
    positions = trace_back(flow.to(image.device).float() * frames_per_unit, num_frames, substeps)
    frames = [image] + [
        F.grid_sample(
            image,
            _to_grid(positions[:, f], height, width),
            mode="bilinear",
            padding_mode="border",
            align_corners=False,
        )
        for f in range(1, num_frames)
    ]
    return torch.stack(frames, dim=2)  # (B, C, F, H, W)


def measure_frames_per_unit(flows: list[np.ndarray], targets: list[np.ndarray], masks: list[np.ndarray]) -> float:
    """The least-squares scale s of measured flows ≈ s x ψ's flow, pooled over clips: video pixels per ψ time unit.

    flows / targets: (T, H, W, 2) each (optical flow of ground-truth clips, ψ's flow); masks (T, H, W): where smoke
    is. Pooling (not a per-clip median) weighs clips by how much of their smoke moves.
    """
    num = sum(float(np.sum(f[m] * g[m])) for f, g, m in zip(flows, targets, masks))
    den = sum(float(np.sum(g[m] * g[m])) for g, m in zip(targets, masks))
    if not den > 0.0:
        raise ValueError("measure_frames_per_unit: expected clips whose ψ moves inside the smoke, got none")
    return num / den
