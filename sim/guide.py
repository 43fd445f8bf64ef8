"""Guided simulation: a target velocity V_G steers the smoke (Dissertation Sec. 5.5, eq. 5.11-5.12)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from smoke_video.psi_image import psi_nodes
from smoke_video.sim.grid import centres_to_u_faces, centres_to_v_faces
from smoke_video.sim.stream_function import velocity_from_stream


@dataclass(frozen=True)
class GuideField:
    """Target velocity on the MAC grid (y-up) and where it applies.

    f = alpha * y_hat + c / dt * (V_G - V_S) inside the region Omega (eq. 5.11-5.12). A uniform
    alpha * y_hat is a pure gradient in a closed box that the projection would remove, so here
    the alpha term is weighted by the smoke density (it lifts the smoke, like buoyancy).
    """

    u: np.ndarray  # (H, W+1) target x-velocity V_G on vertical faces
    v: np.ndarray  # (H+1, W) target y-velocity V_G on horizontal faces
    mask: np.ndarray | None = None  # (H, W) region Omega (bool or weights in [0, 1]); None = everywhere
    c: float = 1.0  # guidance strength c (dissertation: 1 by default, [0.3, 1.3] works)
    alpha: float = 0.0  # upward force alpha per unit density

    def check(self, height: int, width: int) -> None:
        """Raise ValueError unless the guide matches an (H, W) grid."""
        if self.u.shape != (height, width + 1) or self.v.shape != (height + 1, width):
            raise ValueError(
                f"GuideField: expected u {(height, width + 1)} and v {(height + 1, width)}, "
                f"got u {self.u.shape} and v {self.v.shape}"
            )
        if self.mask is not None and self.mask.shape != (height, width):
            raise ValueError(f"GuideField.mask: expected shape {(height, width)}, got {self.mask.shape}")
        if not (np.isfinite(self.u).all() and np.isfinite(self.v).all()):
            raise ValueError("GuideField: expected finite target velocities, got NaN or Inf")


def guide_force(
    guide: GuideField, u: np.ndarray, v: np.ndarray, density: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Guiding acceleration on the interior faces: (fu (H, W-1), fv (H-1, W))."""
    k = guide.c / dt
    fu = k * (guide.u[:, 1:-1] - u[:, 1:-1])
    fv = k * (guide.v[1:-1, :] - v[1:-1, :])
    if guide.mask is not None:
        m = guide.mask.astype(u.dtype)
        fu = fu * centres_to_u_faces(m)
        fv = fv * centres_to_v_faces(m)
    if guide.alpha != 0.0:
        fv = fv + guide.alpha * centres_to_v_faces(density)
    return fu.astype(u.dtype, copy=False), fv.astype(v.dtype, copy=False)


def guide_from_psi_image(
    psi: np.ndarray,
    height: int,
    width: int,
    c: float = 1.0,
    alpha: float = 0.0,
    mask: np.ndarray | None = None,
) -> GuideField:
    """A GuideField whose V_G is the velocity of an image-layout psi (H', W') (e.g. a generated one).

    psi (docs/conventions.md: the pixels' top-left corner nodes, row 0 = top, units of velocity x
    pixels) is resized to the (height, width) grid with its values scaled by the size ratio (psi ~
    speed x length, so speeds in cells per unit time are kept), completed to all nodes
    (`psi_image.psi_nodes`), flipped y-up, shifted so the mean of its stored walls (top row, left
    column) is 0 and pinned to 0 on all four walls (u.n = 0), then differentiated on the MAC grid (`velocity_from_stream`, the MAC form of
    `psi_image.image_velocity_from_psi`), so V_G is exactly divergence-free and, for a psi the
    simulator stored, exactly the stored flow. `mask` is image-layout (height, width).
    """

    psi = np.asarray(psi, dtype=np.float32)
    if psi.ndim != 2 or min(psi.shape) < 2:
        raise ValueError(f"guide_from_psi_image: expected psi of shape (H, W) with H, W >= 2, got {psi.shape}")
    if not np.isfinite(psi).all():
        raise ValueError("guide_from_psi_image: expected a finite psi, got NaN or Inf")
    if psi.shape != (height, width):
        scale = np.sqrt((height / psi.shape[0]) * (width / psi.shape[1]))
        psi = cv2.resize(psi, (width, height), interpolation=cv2.INTER_LINEAR) * scale
    wall = np.concatenate(
        [psi[0], psi[1:, 0]]
    ).mean()  # the stored walls (top row, left column): 0 for the simulator's
    nodes = np.ascontiguousarray(psi_nodes(psi - wall)[::-1])  # (H+1, W+1) y-up
    nodes[0], nodes[-1], nodes[:, 0], nodes[:, -1] = 0.0, 0.0, 0.0, 0.0
    u, v = velocity_from_stream(nodes)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (height, width):
            raise ValueError(f"guide_from_psi_image: expected a mask of shape {(height, width)}, got {mask.shape}")
        mask = mask[::-1].copy()  # y-up, like the MAC fields
    return GuideField(u=u, v=v, mask=mask, c=c, alpha=alpha)
