"""Advection: constants are exact, the limiter adds no extrema, MacCormack beats semi-Lagrangian, mass budget."""

import numpy as np

from smoke_video.sim.advect import advect_maccormack, advect_scalar, advect_velocity
from smoke_video.sim.analytic import taylor_green_psi
from smoke_video.sim.params import SimParams
from smoke_video.sim.simulate import simulate
from smoke_video.sim.sources import disc_coverage
from smoke_video.sim.stream_function import velocity_from_stream


def _vortex(n=32, amp=1.5):
    return velocity_from_stream(taylor_green_psi(n, amp).astype(np.float32))


def test_advecting_a_constant_field_is_exact():
    u, v = _vortex()
    f = np.full((32, 32), 0.7, np.float32)
    assert np.array_equal(advect_scalar(f, u, v, 1.0), f)
    assert np.array_equal(advect_maccormack(f, u, v, 1.0), f)


def test_zero_velocity_advection_is_identity():
    u = np.zeros((16, 17), np.float32)
    v = np.zeros((17, 16), np.float32)
    f = np.random.default_rng(0).random((16, 16)).astype(np.float32)
    assert np.array_equal(advect_maccormack(f, u, v, 1.0), f)
    au, av = advect_velocity(u, v, 1.0)
    assert not au.any() and not av.any()


def test_maccormack_limiter_adds_no_new_extrema():
    u, v = _vortex()
    f = np.zeros((32, 32), np.float32)
    f[8:20, 10:14] = 1.0
    for _ in range(10):
        f = advect_maccormack(f, u, v, 1.0)
        assert f.min() >= 0.0 and f.max() <= 1.0


def _blob(n=32):
    x = np.arange(n) + 0.5
    return np.exp(-((x[None, :] - 10) ** 2 + (x[:, None] - 16) ** 2) / 8.0).astype(np.float32)


def test_maccormack_is_less_diffusive_than_semi_lagrangian():
    u, v = _vortex()
    sl = mc = _blob()
    for _ in range(30):
        sl = advect_scalar(sl, u, v, 1.0)
        mc = advect_maccormack(mc, u, v, 1.0)
    assert mc.max() > sl.max() + 0.05


def test_velocity_advection_keeps_walls_closed():
    u, v = _vortex()
    au, av = advect_velocity(u, v, 1.0)
    assert np.all(au[:, [0, -1]] == 0) and np.all(av[[0, -1], :] == 0)
    assert np.abs(au - u).max() > 0  # it did move something


def test_density_gained_matches_emitted():
    n, steps = 48, 30
    src = ((24.0, 16.0, 4.0),)
    params = SimParams(
        height=n,
        width=n,
        buoyancy=0.02,
        wind_strength=0.0,
        vorticity_eps=0.0,
        warmup_steps=0,
        sources=src,
        source_rate=0.1,
    )
    states = list(simulate(params, np.random.default_rng(0), steps))
    emitted = params.source_rate * params.dt * disc_coverage(n, n, src).sum() * steps
    gained = float(states[-1].density.sum(dtype=np.float64))
    assert np.abs(states[-1].v).max() > 0.05  # the smoke did rise
    assert abs(gained - emitted) <= 0.03 * emitted
