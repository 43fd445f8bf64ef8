"""psi_advection: ψ's flow carries a frame the way the simulator's smoke moves."""

import numpy as np
import pytest
import torch

from smoke_video.psi_advection import advect_image, flow_from_psi, measure_frames_per_unit


def _uniform_right(height: int, width: int, speed: float) -> torch.Tensor:
    """ψ whose flow is `speed` px per unit rightward everywhere (u = dψ/dy, rows grow downward)."""
    rows = torch.arange(height, dtype=torch.float32)[:, None].expand(height, width)
    return (speed * (height - rows))[None]


def test_flow_of_a_linear_psi_is_uniform():
    flow = flow_from_psi(_uniform_right(16, 16, 1.5))
    assert flow.shape == (1, 16, 16, 2)
    inner = flow[0, :-1, :-1]  # the last row / column border the zero node padding
    torch.testing.assert_close(inner[..., 0], torch.full_like(inner[..., 0], 1.5))
    torch.testing.assert_close(inner[..., 1], torch.zeros_like(inner[..., 1]))


def test_a_blob_moves_along_the_flow_by_frames_per_unit_pixels_per_frame():
    image = torch.zeros(1, 1, 32, 32)
    image[0, 0, 14:18, 6:10] = 1.0
    flow = flow_from_psi(_uniform_right(32, 32, 1.0))
    frames = advect_image(image, flow, num_frames=5, frames_per_unit=2.0)  # (1, 1, 5, 32, 32)
    assert frames.shape == (1, 1, 5, 32, 32)
    torch.testing.assert_close(frames[:, :, 0], image)  # frame 0 is the image itself
    cols = torch.arange(32.0)
    centroid = [(f[0, 0].sum(0) * cols).sum() / f[0, 0].sum() for f in frames.unbind(2)]
    for f, c in enumerate(centroid):
        assert float(c) == pytest.approx(7.5 + 2.0 * f, abs=0.05), f
    still = advect_image(image, flow, num_frames=3, frames_per_unit=0.0)
    torch.testing.assert_close(still, image[:, :, None].expand(-1, -1, 3, -1, -1))


def test_measured_scale_is_the_least_squares_fit():
    g = np.random.default_rng(0).normal(size=(3, 4, 4, 2))
    mask = np.ones((3, 4, 4), bool)
    assert measure_frames_per_unit([0.7 * g], [g], [mask]) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="expected clips whose ψ moves"):
        measure_frames_per_unit([g], [np.zeros_like(g)], [mask])


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"expected a finite ψ \(B, H, W\)"):
        flow_from_psi(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="expected flow"):
        advect_image(torch.zeros(1, 3, 8, 8), torch.zeros(1, 4, 4, 2), 2)
