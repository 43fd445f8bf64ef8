"""Guidance from an image-layout psi (a generated stream function driving a simulation)."""

import cv2
import numpy as np
import pytest

from smoke_video.sim.analytic import taylor_green_psi
from smoke_video.sim.frame import frame_fields
from smoke_video.sim.grid import relative_divergence
from smoke_video.sim.guide import guide_from_psi_image
from smoke_video.sim.params import SimParams
from smoke_video.sim.scene import random_scene_params
from smoke_video.sim.simulate import simulate
from smoke_video.sim.state import SmokeState
from smoke_video.sim.stream_function import velocity_from_stream


def _cos(a, b):
    return float((a * b).sum() / (np.linalg.norm(a) * np.linalg.norm(b)))


@pytest.mark.parametrize("psi_size, min_cos", [(48, 0.93), (24, 0.85), (96, 0.93)])
def test_guide_from_frame_psi_reproduces_the_flow(psi_size, min_cos):
    n = 48
    params = random_scene_params(np.random.default_rng(3), n, n, family="wind", warmup_steps=20)
    state = list(simulate(params, np.random.default_rng(3), 12))[-1]  # an asymmetric flow: catches flips
    u, v = state.u, state.v
    ff = frame_fields(state)
    psi = cv2.resize(ff.psi, (psi_size, psi_size), interpolation=cv2.INTER_AREA) * (psi_size / n)
    guide = guide_from_psi_image(psi, n, n)
    assert guide.u.shape == u.shape and guide.v.shape == v.shape
    assert relative_divergence(guide.u, guide.v) < 1e-5
    assert np.all(guide.u[:, [0, -1]] == 0) and np.all(guide.v[[0, -1], :] == 0)  # u.n = 0
    # resizing psi smooths the finest scales a little; a flipped axis gives ~0.15
    assert _cos(guide.u, u) > min_cos and _cos(guide.v, v) > min_cos
    speed = np.hypot(guide.u[:, 1:], guide.v[1:, :]).mean() / np.hypot(u[:, 1:], v[1:, :]).mean()
    assert 0.8 < speed < 1.2  # resizing psi keeps speeds in cells per unit time


def test_guide_from_the_stored_psi_is_the_simulated_flow_exactly():
    params = random_scene_params(np.random.default_rng(5), 40, 48, family="noise", warmup_steps=20)
    state = list(simulate(params, np.random.default_rng(5), 10))[-1]
    guide = guide_from_psi_image(frame_fields(state).psi, 40, 48)
    scale = max(np.abs(state.u).max(), np.abs(state.v).max())
    assert np.abs(guide.u - state.u).max() <= 1e-5 * scale and np.abs(guide.v - state.v).max() <= 1e-5 * scale


def test_psi_guided_simulation_follows_the_psi():
    n = 32
    u, v = velocity_from_stream(taylor_green_psi(n, 0.5).astype(np.float32))
    psi = frame_fields(SmokeState(u=u, v=v, density=np.zeros((n, n), np.float32))).psi
    params = SimParams(height=n, width=n, buoyancy=0.02, wind_strength=0.0, warmup_steps=0, sources=((16, 8, 3),))
    free = list(simulate(params, np.random.default_rng(0), 10))[-1]
    guided = list(simulate(params, np.random.default_rng(0), 10, guide=guide_from_psi_image(psi, n, n, c=0.5)))[-1]
    assert _cos(guided.u, u) > 0.9 > _cos(free.u, u)


def test_bad_psi_is_rejected():
    with pytest.raises(ValueError, match=r"shape \(H, W\)"):
        guide_from_psi_image(np.zeros((2, 4, 4)), 8, 8)
    with pytest.raises(ValueError, match="finite"):
        guide_from_psi_image(np.full((4, 4), np.nan), 8, 8)
    with pytest.raises(ValueError, match="mask"):
        guide_from_psi_image(np.zeros((8, 8)), 8, 8, mask=np.ones((4, 4), bool))
