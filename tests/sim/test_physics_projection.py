"""Pressure projection: divergence-free results (DCT and PCG with obstacles), idempotence, Taylor-Green."""

import numpy as np
import pytest

from smoke_video.sim.analytic import random_velocity, taylor_green_faces, taylor_green_psi
from smoke_video.sim.grid import divergence, relative_divergence
from smoke_video.sim.params import SimParams
from smoke_video.sim.project import project_cg, project_direct
from smoke_video.sim.state import SmokeState
from smoke_video.sim.step import SceneFields, step
from smoke_video.sim.stream_function import velocity_from_stream


@pytest.mark.parametrize("shape", [(32, 32), (24, 40), (64, 64), (384, 384)])
def test_random_field_ends_divergence_free_direct(shape):
    u, v = random_velocity(np.random.default_rng(0), *shape)
    assert relative_divergence(u, v) > 0.1
    pu, pv = project_direct(u, v)
    assert pu.dtype == np.float32
    assert relative_divergence(pu, pv) <= 1e-5
    assert np.all(pu[:, [0, -1]] == 0) and np.all(pv[[0, -1], :] == 0)


def _obstacle(h, w):
    solid = np.zeros((h, w), bool)
    solid[h // 3 : h // 2, w // 4 : w // 2] = True
    solid[2 * h // 3 :, 3 * w // 4 : 3 * w // 4 + 3] = True  # a wall attached to the top
    return solid


def test_random_field_ends_divergence_free_cg_with_obstacle():
    h, w = 32, 40
    u, v = random_velocity(np.random.default_rng(1), h, w)
    solid = _obstacle(h, w)
    pu, pv, iters = project_cg(u, v, solid)
    assert iters > 0
    assert relative_divergence(pu, pv) <= 1e-5
    # no flow through any face of a solid cell
    fluid = ~solid
    assert np.all(pu[:, 1:-1][~(fluid[:, 1:] & fluid[:, :-1])] == 0)
    assert np.all(pv[1:-1, :][~(fluid[1:, :] & fluid[:-1, :])] == 0)


def test_cg_without_obstacle_matches_direct():
    u, v = random_velocity(np.random.default_rng(2), 32, 32, np.float64)
    du, dv = project_direct(u, v)
    cu, cv, _ = project_cg(u, v, None, tol=1e-12)
    assert np.allclose(du, cu, atol=1e-9) and np.allclose(dv, cv, atol=1e-9)


@pytest.mark.parametrize("method", ["direct", "cg"])
def test_projecting_twice_changes_nothing(method):
    u, v = random_velocity(np.random.default_rng(3), 32, 32)
    solid = _obstacle(32, 32) if method == "cg" else None

    def proj(a, b):
        return project_direct(a, b) if method == "direct" else project_cg(a, b, solid)[:2]

    u1, v1 = proj(u, v)
    u2, v2 = proj(u1, v1)
    scale = max(np.abs(u1).max(), np.abs(v1).max())
    assert np.abs(u2 - u1).max() <= 1e-5 * scale and np.abs(v2 - v1).max() <= 1e-5 * scale
    assert np.abs(u1 - u).max() > 0.1  # the first projection did change the field


def test_projection_keeps_a_divergence_free_field():
    u, v = velocity_from_stream(taylor_green_psi(32, 1.0).astype(np.float32))
    pu, pv = project_direct(u, v)
    assert np.abs(pu - u).max() <= 1e-5 and np.abs(pv - v).max() <= 1e-5


def test_taylor_green_keeps_shape_and_energy():
    n, amp, steps = 48, 0.5, 40
    u0, v0 = velocity_from_stream(taylor_green_psi(n, amp).astype(np.float32))
    params = SimParams(height=n, width=n, buoyancy=0.0, wind_strength=0.0, vorticity_eps=0.0, warmup_steps=0)
    state = SmokeState(u=u0, v=v0, density=np.zeros((n, n), np.float32))
    for _ in range(steps):
        state = step(state, params, 1.0, SceneFields())
    e0 = float((u0**2).sum() + (v0**2).sum())
    e1 = float((state.u**2).sum() + (state.v**2).sum())
    corr = float((u0 * state.u).sum() + (v0 * state.v).sum()) / np.sqrt(e0 * e1)
    assert 0.9 <= e1 / e0 <= 1.0 + 1e-6
    assert corr >= 0.999
    assert relative_divergence(state.u, state.v) <= 1e-5


def test_taylor_green_analytic_faces_projected_stay_close():
    u, v = taylor_green_faces(64, 1.0)
    # Taylor-Green sampled at the MAC faces happens to be discretely divergence-free too
    assert np.abs(divergence(u, v)).max() <= 1e-6
    pu, pv = project_direct(u, v)
    assert np.abs(pu - u).max() <= 1e-5 and np.abs(pv - v).max() <= 1e-5
