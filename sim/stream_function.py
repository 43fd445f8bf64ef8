"""Stream function of a MAC velocity field: -lap psi = w with psi = 0 on the walls, solved exactly by DST-I
(Dissertation Sec. 3.4, eq. 3.24-3.27; the Helmholtz-Hodge solenoidal part, Sec. 7.1.2).

psi lives on the grid nodes (H+1, W+1), y-up: psi[j, i] at (x, y) = (i, j). With
u[j, i] = psi[j+1, i] - psi[j, i] (= dpsi/dy) and v[j, i] = -(psi[j, i+1] - psi[j, i]) (= -dpsi/dx)
every psi gives a discretely divergence-free MAC field with u.n = 0 on the walls, and the nodal
curl of that field is exactly the 5-point -lap psi: velocity -> psi -> velocity is the identity
(to round-off) on divergence-free box flows, and projects any other field onto them.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.fft

from smoke_video.sim.grid import curl_nodes


@functools.lru_cache(maxsize=16)
def dirichlet_eigenvalues(height: int, width: int, dtype: str) -> np.ndarray:
    """Eigenvalues (H-1, W-1) of the Dirichlet 5-point Laplacian on the interior nodes in the DST-I basis."""
    ky = 2.0 * np.cos(np.pi * np.arange(1, height) / height) - 2.0
    kx = 2.0 * np.cos(np.pi * np.arange(1, width) / width) - 2.0
    lam = (ky[:, None] + kx[None, :]).astype(dtype)
    lam.setflags(write=False)
    return lam


def stream_function(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Nodal psi (H+1, W+1) with -lap psi = curl(u, v) and psi = 0 on the walls; solved in the dtype of `u`."""
    h, w = u.shape[0], v.shape[1]
    omega = curl_nodes(u, v)  # (H-1, W-1)
    lam = dirichlet_eigenvalues(h, w, omega.dtype.name)
    wh = scipy.fft.dstn(-omega, type=1, norm="ortho", workers=1)
    wh /= lam
    psi = np.zeros((h + 1, w + 1), u.dtype)
    psi[1:-1, 1:-1] = scipy.fft.idstn(wh, type=1, norm="ortho", workers=1)
    return psi


def velocity_from_stream(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MAC velocity from nodal psi (H+1, W+1): u = dpsi/dy (H, W+1), v = -dpsi/dx (H+1, W) (eq. 3.24)."""
    return psi[1:, :] - psi[:-1, :], -(psi[:, 1:] - psi[:, :-1])
