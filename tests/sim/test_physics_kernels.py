"""The compiled kernels agree with the NumPy reference operators (same schemes, float32 round-off)."""

import numpy as np
import pytest

from smoke_video.sim.advect import advect_maccormack, advect_velocity
from smoke_video.sim.analytic import random_velocity, taylor_green_psi
from smoke_video.sim.grid import divergence
from smoke_video.sim.guide import GuideField
from smoke_video.sim.kernels import (
    advect_maccormack_fast,
    advect_velocity_fast,
    divergence_fast,
    subtract_gradient_inplace,
)
from smoke_video.sim.project import project_direct, subtract_gradient
from smoke_video.sim.scene import random_scene_params
from smoke_video.sim.simulate import warm_up
from smoke_video.sim.step import reference_substep, step, substep
from smoke_video.sim.stream_function import velocity_from_stream


def _smooth_density(h, w):
    x = np.arange(w) + 0.5
    y = np.arange(h) + 0.5
    return (np.exp(-((x[None, :] - w / 3) ** 2 + (y[:, None] - h / 2) ** 2) / 30.0)).astype(np.float32)


def test_advection_kernels_match_reference():
    h, w = 24, 40
    u, v = project_direct(*random_velocity(np.random.default_rng(0), h, w))
    u, v = 0.7 * u, 0.7 * v
    fu, fv = advect_velocity_fast(u, v, 1.3)
    ru, rv = advect_velocity(u, v, 1.3)
    assert np.abs(fu - ru).max() <= 1e-5 and np.abs(fv - rv).max() <= 1e-5
    rho = _smooth_density(h, w)
    assert np.abs(advect_maccormack_fast(rho, u, v, 1.3) - advect_maccormack(rho, u, v, 1.3)).max() <= 1e-4
    assert np.abs(divergence_fast(u, v) - divergence(u, v)).max() == 0
    p = _smooth_density(h, w)  # any cell field stands in for a pressure
    ref_u, ref_v = subtract_gradient(u, v, p)
    fast_u, fast_v = u.copy(), v.copy()
    subtract_gradient_inplace(fast_u, fast_v, p)
    assert np.abs(fast_u - ref_u).max() <= 1e-6 and np.abs(fast_v - ref_v).max() <= 1e-6
    assert np.abs(ref_u - u).max() > 1e-3  # the gradient was subtracted


@pytest.mark.parametrize("family", ["wind", "noise"])
@pytest.mark.parametrize("guided", [False, True])
def test_compiled_substep_matches_reference(family, guided):
    n = 32
    params = random_scene_params(np.random.default_rng(4), n, n, family=family, warmup_steps=15)
    state, params, fields = warm_up(params, np.random.default_rng(0))
    for _ in range(5):
        state = step(state, params, 1.0, fields)
    guide = None
    if guided:
        gu, gv = velocity_from_stream(taylor_green_psi(n, 0.3).astype(np.float32))
        guide = GuideField(gu, gv, None, c=0.5, alpha=0.01)
    fast = substep(state, params, 1.0, fields, guide)
    ref = reference_substep(state, params, 1.0, fields, guide)
    scale = max(np.abs(ref.u).max(), np.abs(ref.v).max())
    assert scale > 1e-3
    assert np.abs(fast.u - ref.u).max() <= 1e-4 * scale and np.abs(fast.v - ref.v).max() <= 1e-4 * scale
    assert np.abs(fast.density - ref.density).max() <= 1e-4 * max(ref.density.max(), 1e-6)


def test_kernels_give_identical_results_on_one_and_two_threads():
    from smoke_video.sim.kernels import set_threads
    from smoke_video.sim.simulate import simulate

    params = random_scene_params(np.random.default_rng(2), 40, 40, warmup_steps=5)
    one = list(simulate(params, np.random.default_rng(0), 5))[-1]
    try:
        set_threads(2)
        two = list(simulate(params, np.random.default_rng(0), 5))[-1]
    finally:
        set_threads(1)
    assert np.array_equal(one.u, two.u) and np.array_equal(one.density, two.density)
    with pytest.raises(ValueError, match="set_threads"):
        set_threads(0)


def test_no_kernel_uses_fast_math():
    # fast-math ('contract', 'reassoc') lets LLVM fuse multiply-adds and reorder sums per CPU, so one
    # seed could give different bytes on different machines (sim/kernels.py docstring)
    import numba

    from smoke_video.sim import kernels, streamlines

    dispatchers = [
        obj
        for mod in (kernels, streamlines)
        for obj in vars(mod).values()
        if isinstance(obj, numba.core.registry.CPUDispatcher)
    ]
    assert len(dispatchers) >= 10
    assert [d.__name__ for d in dispatchers if d.targetoptions.get("fastmath")] == []
