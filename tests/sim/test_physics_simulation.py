"""Whole-step behaviour: determinism, NaN detection, CFL substeps, guidance, obstacles, forcing."""

import math

import numpy as np
import pytest

from smoke_video.sim.analytic import taylor_green_psi
from smoke_video.sim.frame import frame_fields
from smoke_video.sim.grid import centres_to_u_faces, relative_divergence
from smoke_video.sim.guide import GuideField
from smoke_video.sim.params import SimParams
from smoke_video.sim.scene import random_scene_params
from smoke_video.sim.simulate import simulate, warm_up
from smoke_video.sim.state import SmokeState
from smoke_video.sim.step import SimulationDiverged, step, substeps
from smoke_video.sim.stream_function import velocity_from_stream


def _run(seed, n=32, frames=8, family=None):
    params = random_scene_params(np.random.default_rng(seed), n, n, family=family, warmup_steps=10)
    return list(simulate(params, np.random.default_rng(seed + 100), frames))


def test_same_seed_gives_identical_result():
    a, b = _run(0), _run(0)
    for sa, sb in zip(a, b):
        assert np.array_equal(sa.u, sb.u) and np.array_equal(sa.v, sb.v)
        assert np.array_equal(sa.density, sb.density)


def test_different_seed_gives_different_result():
    a, b = _run(0), _run(1)
    assert not np.array_equal(a[-1].density, b[-1].density)


@pytest.mark.parametrize("family", ["wind", "noise"])
def test_random_scenes_make_moving_smoke_and_stay_divergence_free(family):
    states = _run(3, n=48, frames=20, family=family)
    last = states[-1]
    assert last.density.max() > 0.1
    assert np.hypot(last.u, 0).max() > 0.01
    assert relative_divergence(last.u, last.v) <= 1e-5
    assert last.step_index == 10 + 20 and math.isclose(last.time, 30.0)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_rectangular_grids_and_dtypes(dtype):
    params = random_scene_params(np.random.default_rng(7), 24, 56, warmup_steps=10, dtype=dtype)
    last = list(simulate(params, np.random.default_rng(0), 10))[-1]
    assert last.u.shape == (24, 57) and last.v.shape == (25, 56) and last.density.shape == (24, 56)
    assert last.u.dtype == last.density.dtype == np.dtype(dtype)
    assert last.density.max() > 0 and relative_divergence(last.u, last.v) <= 1e-5
    assert frame_fields(last).psi.dtype == np.float32


def test_nan_detection_raises_naming_the_step():
    params = SimParams(height=16, width=16, warmup_steps=0)
    state = SmokeState.zeros(16, 16).replace(step_index=7)
    state.density[3, 3] = np.nan
    with pytest.raises(SimulationDiverged, match=r"step 8.*density.*SimParams\("):
        step(state, params)


def test_cfl_substeps_follow_the_speed():
    params = SimParams(height=16, width=16, cfl=1.0, max_substeps=5)
    state = SmokeState.zeros(16, 16)
    assert substeps(state, params, 1.0) == 1
    state.u[4, 4] = 2.5
    assert substeps(state, params, 1.0) == 3
    state.u[4, 4] = 100.0
    assert substeps(state, params, 1.0) == 5


def test_uniform_force_in_closed_box_is_removed_by_projection():
    # a jet far wider than the box is a uniform force: a pure gradient in a closed box
    params = SimParams(height=32, width=32, buoyancy=0.0, wind_strength=0.05, wind_width=1e4, warmup_steps=5)
    state, _, _ = warm_up(params, np.random.default_rng(0))
    assert np.abs(state.u).max() < 1e-5 and np.abs(state.v).max() < 1e-5
    jet = params.replace(wind_width=0.2)
    state, _, _ = warm_up(jet, np.random.default_rng(0))
    assert np.abs(state.u).max() > 0.05


def test_sources_are_placed_where_the_flow_is_fast():
    params = SimParams(height=48, width=48, wind_strength=0.02, wind_angle=0.0, wind_width=0.1, warmup_steps=20)
    state, resolved, fields = warm_up(params, np.random.default_rng(0))
    ((x, y, r),) = resolved.sources
    ff = frame_fields(state)
    speed = np.hypot(ff.u, ff.v)[::-1]  # back to y-up
    assert speed[int(y), int(x)] >= 0.5 * speed.max()
    assert fields.emission.sum() > 0


def test_guided_simulation_moves_velocity_toward_target():
    n = 32
    gu, gv = velocity_from_stream(taylor_green_psi(n, 0.5).astype(np.float32))
    mask = np.zeros((n, n), bool)
    mask[4:-4, 4:-4] = True
    params = SimParams(height=n, width=n, buoyancy=0.02, wind_strength=0.0, warmup_steps=0, sources=((16, 8, 3),))
    free = list(simulate(params, np.random.default_rng(0), 10))[-1]
    guided = list(simulate(params, np.random.default_rng(0), 10, guide=GuideField(gu, gv, mask, c=0.5)))[-1]

    inside_u = centres_to_u_faces(mask.astype(float)) == 1  # u faces with both cells in the region

    def err(s):
        return float(np.sqrt(((s.u[:, 1:-1] - gu[:, 1:-1])[inside_u] ** 2).sum()))

    assert err(guided) < 0.2 * err(free)


def test_obstacle_blocks_flow_and_smoke():
    n = 32
    solid = np.zeros((n, n), bool)
    solid[18:22, 8:24] = True  # a shelf above the source
    params = SimParams(height=n, width=n, projection="cg", warmup_steps=0, sources=((16, 8, 3),), buoyancy=0.05)
    last = list(simulate(params, np.random.default_rng(0), 15, obstacle=solid))[-1]
    assert np.all(last.density[solid] == 0)
    assert np.all(last.v[18:23, 8:24] == 0)  # faces below, inside and above the shelf
    assert relative_divergence(last.u, last.v) <= 1e-5
    with pytest.raises(ValueError, match="projection='cg'"):
        list(simulate(params.replace(projection="direct"), np.random.default_rng(0), 1, obstacle=solid))


@pytest.mark.parametrize(
    ("field", "value"),
    [("height", 0), ("width", 2.5), ("dt", -1.0), ("family", "storm"), ("projection", "lu"), ("cfl", 0.0)],
)
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"SimParams.{field}"):
        SimParams(**{field: value})


def test_params_round_trip_through_dict():
    p = random_scene_params(np.random.default_rng(5), 40, 56).replace(sources=((1.0, 2.0, 3.0),))
    assert SimParams.from_dict(p.to_dict()) == p


def test_frame_fields_are_image_layout():
    state = SmokeState.zeros(8, 12)
    state.density[0, 3] = 1.0  # bottom row, y-up
    state.v[1:-1, 5] = 2.0  # an upward column (not divergence-free, fine for a layout test)
    ff = frame_fields(state)
    assert ff.density.shape == (8, 12) and ff.density.dtype == np.float32
    assert ff.density[-1, 3] == 1.0  # last image row = bottom
    assert ff.v[3, 5] == 2.0 and ff.psi.shape == (8, 12)


@pytest.mark.parametrize("shape", [(4, 4), (5, 7), (8, 64)])
def test_tiny_and_thin_grids_run_end_to_end(shape):
    params = random_scene_params(np.random.default_rng(0), *shape, warmup_steps=3)
    last = list(simulate(params, np.random.default_rng(0), 3))[-1]
    assert last.density.sum() > 0
    assert np.isfinite(frame_fields(last).psi).all()


def test_resolved_sources_reproduce_the_scene():
    params = random_scene_params(np.random.default_rng(9), 32, 32, warmup_steps=8)
    auto = list(simulate(params, np.random.default_rng(5), 4))
    resolved = warm_up(params, np.random.default_rng(5))[1]
    assert resolved.sources is not None and len(resolved.sources) == params.n_sources
    again = list(simulate(resolved, np.random.default_rng(123), 4))
    assert all(np.array_equal(a.density, b.density) and np.array_equal(a.u, b.u) for a, b in zip(auto, again))
