"""Guided simulation: a target velocity V_G steers the smoke (Dissertation Sec. 5.5, eq. 5.11-5.12)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoke_video.sim.grid import centres_to_u_faces, centres_to_v_faces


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
