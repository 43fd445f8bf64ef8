"""Per-frame fields in image layout for the dataset: density, cell-centred velocity and psi."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoke_video.sim.grid import centred_velocity
from smoke_video.sim.state import SmokeState
from smoke_video.sim.stream_function import stream_function


@dataclass(frozen=True)
class FrameFields:
    """One frame, all float32 (H, W), IMAGE layout (row 0 = top of the picture), cell-centred.

    `u` is the rightward and `v` the *upward* (physical) velocity in cells per unit time;
    `psi` is the nodal stream function at each pixel's top-left corner (row 0 = the top wall,
    column 0 = the left wall; the bottom and right walls, psi = 0, are implied), so that
    `smoke_video.psi_image.image_velocity_from_psi(psi)` returns exactly (u, v).
    """

    density: np.ndarray  # (H, W) smoke density
    u: np.ndarray  # (H, W) x-velocity (rightward)
    v: np.ndarray  # (H, W) y-velocity (upward)
    psi: np.ndarray  # (H, W) stream function at the pixels' top-left corners


def frame_fields(state: SmokeState) -> FrameFields:
    """Convert a y-up MAC state into image-layout cell-centred fields (flips rows)."""
    uc, vc = centred_velocity(state.u, state.v)
    psi = stream_function(state.u, state.v)  # (H+1, W+1) nodes, y-up
    psi_c = psi[1:, :-1]  # (H, W): node (x, y) = (i, j + 1), the top-left corner of cell (i, j); drops two zero walls

    def img(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(a[::-1], dtype=np.float32)

    return FrameFields(density=img(state.density), u=img(uc), v=img(vc), psi=img(psi_c))
