"""Stream function: Taylor-Green psi is analytic, velocity -> psi -> velocity round trip, psi image layout."""

import numpy as np

from smoke_video.sim.analytic import random_velocity, taylor_green_faces, taylor_green_psi
from smoke_video.sim.frame import frame_fields
from smoke_video.sim.grid import divergence
from smoke_video.sim.project import project_direct
from smoke_video.sim.state import SmokeState
from smoke_video.sim.stream_function import stream_function, velocity_from_stream


def test_taylor_green_psi_matches_analytic():
    n, amp = 64, 1.0
    u, v = taylor_green_faces(n, amp)
    psi = stream_function(u, v)
    exact = taylor_green_psi(n, amp)
    assert psi.shape == (n + 1, n + 1)
    assert np.all(psi[0] == 0) and np.all(psi[:, -1] == 0)
    assert np.abs(psi - exact).max() <= 2e-3 * np.abs(exact).max()


def test_velocity_stream_velocity_round_trip():
    u, v = project_direct(*random_velocity(np.random.default_rng(0), 24, 40))
    ru, rv = velocity_from_stream(stream_function(u, v))
    scale = max(np.abs(u).max(), np.abs(v).max())
    assert np.abs(ru - u).max() <= 1e-5 * scale and np.abs(rv - v).max() <= 1e-5 * scale


def test_velocity_from_stream_is_divergence_free_with_closed_walls():
    psi = np.zeros((17, 21))
    psi[1:-1, 1:-1] = np.random.default_rng(1).standard_normal((15, 19))
    u, v = velocity_from_stream(psi)
    assert np.abs(divergence(u, v)).max() <= 1e-12
    assert np.all(u[:, [0, -1]] == 0) and np.all(v[[0, -1], :] == 0)


def test_stream_function_drops_the_divergent_part():
    u, v = random_velocity(np.random.default_rng(2), 32, 32, np.float64)
    pu, pv = project_direct(u, v)
    assert np.allclose(stream_function(u, v), stream_function(pu, pv), atol=1e-9)


def test_frame_psi_sign_convention():
    # counter-clockwise rotation (y-up) has positive vorticity and negative psi at its centre
    n = 32
    u, v = velocity_from_stream(-taylor_green_psi(n, 1.0))
    ff = frame_fields(SmokeState(u=u, v=v, density=np.zeros((n, n))))
    assert ff.psi[n // 2, n // 2] < 0
    # image layout: u = d psi / dy with y up means u = -d psi / d row
    d_row = np.gradient(ff.psi, axis=0)
    assert np.corrcoef(ff.u.ravel(), -d_row.ravel())[0, 1] > 0.99


def test_one_operator_recovers_the_stored_velocity_from_psi():
    # psi_image.image_velocity_from_psi is exact for the simulator's psi (not a smoothed velocity)
    from smoke_video.psi_image import image_velocity_from_psi
    from smoke_video.sim.scene import random_scene_params
    from smoke_video.sim.simulate import simulate

    params = random_scene_params(np.random.default_rng(2), 40, 56, warmup_steps=20)
    state = list(simulate(params, np.random.default_rng(0), 30))[-1]
    ff = frame_fields(state)
    u, v = image_velocity_from_psi(ff.psi)
    scale = max(np.abs(ff.u).max(), np.abs(ff.v).max())
    assert np.abs(u - ff.u).max() <= 1e-5 * scale and np.abs(v - ff.v).max() <= 1e-5 * scale
    assert np.all(ff.psi[0] == 0) and np.all(ff.psi[:, 0] == 0)  # the top and left walls
