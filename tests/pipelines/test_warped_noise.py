"""`warped_video_noise`: the mixed noise prior whose shared part moves along a flow (Go-with-the-Flow's idea)."""

import pytest
import torch

from smoke_video.pipelines.latents import latent_flow, mixed_video_noise, warped_video_noise
from smoke_video.psi_advection import trace_back


def _noise(flow: torch.Tensor, correlation: float = 0.9, seed: int = 0, frames: int = 5) -> torch.Tensor:
    b, h, w, _ = flow.shape
    return warped_video_noise((b, 4, frames, h, w), correlation, flow, torch.Generator().manual_seed(seed))


def test_a_zero_flow_gives_the_mixed_prior_exactly():
    flow = torch.zeros(2, 8, 8, 2)
    expected = mixed_video_noise((2, 4, 5, 8, 8), 0.9, torch.Generator().manual_seed(0))
    assert torch.equal(_noise(flow), expected)


def test_a_uniform_flow_of_whole_cells_moves_the_shared_noise_by_that_many_cells_per_frame():
    flow = torch.zeros(1, 8, 8, 2)
    flow[..., 0] = 1.0  # one cell right per frame
    flow[..., 1] = -2.0  # two rows up per frame
    noise = _noise(flow, correlation=1.0 - 1e-12)
    for f in range(1, 5):
        assert torch.allclose(noise[:, :, f], noise[:, :, 0].roll(shifts=(-2 * f, f), dims=(-2, -1)), atol=1e-5)


def test_every_frame_keeps_unit_variance_and_frames_correlate_by_the_correlation():
    rows, cols = torch.meshgrid(torch.arange(32.0), torch.arange(32.0), indexing="ij")
    flow = torch.stack([torch.sin(rows / 5.0), torch.cos(cols / 7.0)], dim=-1)[None].expand(64, -1, -1, -1)
    noise = _noise(flow.contiguous(), correlation=0.8, frames=4)
    std = noise.std(dim=(0, 1, 3, 4))
    assert torch.all((std - 1.0).abs() < 0.02), std
    assert abs(float(noise.mean())) < 0.02
    same = (noise[:, :, 0] * noise[:, :, 0]).mean()
    assert abs(float(same) - 1.0) < 0.03


def test_trace_back_follows_a_uniform_flow():
    flow = torch.full((1, 4, 4, 2), 0.5)
    positions = trace_back(flow, 3)
    assert positions.shape == (1, 3, 4, 4, 2)
    assert torch.allclose(positions[:, 2] - positions[:, 0], torch.full((1, 4, 4, 2), -1.0))


def test_latent_flow_is_the_image_flow_in_latent_cells_per_frame():
    rows = torch.arange(16, dtype=torch.float32)[:, None].expand(16, 16)
    psi = (3.0 * (16 - rows))[None]  # u = 3 px per unit time, rightwards
    flow = latent_flow(psi, pixels_per_frame=2.0, scale_factor=4)
    assert flow.shape == (1, 4, 4, 2)
    # Interior cells (the last column's pixels sit against ψ's unstored right wall)
    assert torch.allclose(flow[:, :, :3, 0], torch.full((1, 4, 3), 1.5), atol=1e-4)
    assert torch.allclose(flow[:, :, :3, 1], torch.zeros(1, 4, 3), atol=1e-4)


@pytest.mark.parametrize("correlation", [-0.1, 1.0])
def test_bad_arguments_are_named(correlation):
    with pytest.raises(ValueError, match="correlation in \\[0, 1\\)"):
        warped_video_noise((1, 4, 2, 4, 4), correlation, torch.zeros(1, 4, 4, 2))
    with pytest.raises(ValueError, match="expected a finite flow"):
        warped_video_noise((1, 4, 2, 4, 4), 0.5, torch.zeros(1, 3, 4, 2))
