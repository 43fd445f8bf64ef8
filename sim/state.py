"""Simulation state on a MAC (staggered) grid, y-up (Harlow & Welch 1965; Bridson 2015, ch. 2)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SmokeState:
    """Fields at one instant; arrays are y-up (row 0 = bottom), dx = 1.

    - `u`: (H, W+1) x-velocity on vertical faces; u[j, i] sits at (x, y) = (i, j + 0.5).
      Columns 0 and W are the walls and stay 0 (u.n = 0).
    - `v`: (H+1, W) y-velocity on horizontal faces; v[j, i] sits at (i + 0.5, j).
      Rows 0 and H are the walls and stay 0.
    - `density`: (H, W) smoke density at cell centres (i + 0.5, j + 0.5).
    - `time`: simulated time; `step_index`: number of `step` calls taken.
    """

    u: np.ndarray
    v: np.ndarray
    density: np.ndarray
    time: float = 0.0
    step_index: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the cell grid."""
        return self.density.shape

    @classmethod
    def zeros(cls, height: int, width: int, dtype: str | np.dtype = "float32") -> SmokeState:
        """Fluid at rest, no smoke."""
        return cls(
            u=np.zeros((height, width + 1), dtype),
            v=np.zeros((height + 1, width), dtype),
            density=np.zeros((height, width), dtype),
        )

    def replace(self, **changes) -> SmokeState:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def check_shapes(self) -> None:
        """Raise ValueError unless u, v, density have consistent MAC shapes."""
        h, w = self.density.shape
        if self.u.shape != (h, w + 1) or self.v.shape != (h + 1, w):
            raise ValueError(
                f"SmokeState: expected u {(h, w + 1)}, v {(h + 1, w)} for density {(h, w)}, "
                f"got u {self.u.shape}, v {self.v.shape}"
            )
