"""What the dataset's clips contain: the same physics at every size, moving smoke rather than a
layer under the lid, mass conservation, and a "paper-literal" style that keeps Sec. 7.1.1 as written."""

import numpy as np
import pytest

from smoke_video.sim.clip_stats import highband_fraction, smoke_speed, top_band_fraction
from smoke_video.sim.dataset_build import scene_seed
from smoke_video.sim.grid import centred_velocity
from smoke_video.sim.scene import SOURCE_MAX_HEIGHT, random_scene_params, scene_setup
from smoke_video.sim.simulate import run_frames, warm_up


def _clip(params, rng, n_frames):
    """States of a scene after its warm-up, plus the resolved params and the emission rate per step."""
    state, params, fields = warm_up(params, rng)
    rate = params.source_rate * params.dt * float(fields.emission.sum(dtype=np.float64))
    return list(run_frames(state, params, fields, n_frames)), params, rate


def _highband(params, seed, n_frames=60):
    states, _, _ = _clip(params, np.random.default_rng(seed), n_frames)
    return [highband_fraction(*centred_velocity(s.u, s.v)) for s in states[20:]]


@pytest.mark.parametrize("family", ["wind", "noise"])
def test_one_scene_family_has_the_same_spectrum_at_64_and_128(family):
    # The same draws at both sizes (forces scale with the grid): at 64^2 the velocity energy at
    # wavelengths under 4 cells stays under 1 %, and 128^2 downsampled to 64^2 (2x2 mean, speeds / 2)
    # has as little. Unscaled confinement ("paper-literal") puts several times more there at 64^2.
    small, large, literal = [], [], []
    for seed in range(3):
        p64 = random_scene_params(np.random.default_rng(seed), 64, 64, family=family)
        p128 = random_scene_params(np.random.default_rng(seed), 128, 128, family=family)
        small += _highband(p64, seed)
        literal += _highband(random_scene_params(np.random.default_rng(seed), 64, 64, family, "paper-literal"), seed)
        states, _, _ = _clip(p128, np.random.default_rng(seed), 60)
        for s in states[20:]:
            uc, vc = centred_velocity(s.u, s.v)
            down = [0.125 * f.reshape(64, 2, 64, 2).sum(axis=(1, 3)) for f in (uc, vc)]  # mean / 2
            large.append(highband_fraction(*down))
    assert np.median(small) <= 0.01 and np.quantile(small, 0.9) <= 0.015
    assert np.median(large) <= 0.01
    assert np.median(small) < 3.0 * max(np.median(large), 1e-3)
    assert np.median(literal) > 2.0 * np.median(small)


def test_confinement_scales_with_the_grid_and_paper_literal_keeps_the_other_draws():
    a = random_scene_params(np.random.default_rng(4), 64, 64)
    b = random_scene_params(np.random.default_rng(4), 384, 384)
    assert b.vorticity_eps == pytest.approx(6.0 * a.vorticity_eps) and b.buoyancy == pytest.approx(6.0 * a.buoyancy)
    lit = random_scene_params(np.random.default_rng(4), 64, 64, physics="paper-literal")
    assert lit.vorticity_eps == pytest.approx(b.vorticity_eps)  # unscaled: the strength drawn for 384^2
    assert (lit.density_dissipation, lit.source_max_height) == (0.0, 1.0)
    assert a.density_dissipation > 0 and a.source_max_height == SOURCE_MAX_HEIGHT
    changed = {"vorticity_eps", "density_dissipation", "source_max_height"}
    assert lit.replace(**{k: getattr(a, k) for k in changed}) == a
    with pytest.raises(ValueError, match="physics"):
        random_scene_params(np.random.default_rng(4), 64, 64, physics="literal")


def test_paper_length_clips_show_moving_smoke_not_a_lid_layer():
    # The paper preset's timing (40 warm-up steps, frames 80-239 stored) on a 48^2 grid: the median
    # top-band fraction at the last stored frame is <= 0.25 and the smoke in it still moves at least
    # half as fast as at the first stored frame. "paper-literal" keeps the lid layer (the same seeds).
    top, moving, top_literal = [], [], []
    for index in range(8):
        seed = scene_seed(0, index)
        for physics, tops in (("learnable", top), ("paper-literal", top_literal)):
            setup = scene_setup(seed, 48, 48, physics=physics)
            states, params, _ = _clip(setup.params, setup.sim_rng, 240)
            tops.append(top_band_fraction(states[239].density))
            if physics == "learnable":
                assert all(y <= SOURCE_MAX_HEIGHT * 48 for _, y, _ in params.sources)
                first, last = (smoke_speed(s.density, *centred_velocity(s.u, s.v)) for s in (states[80], states[239]))
                moving.append(last / first)
    assert np.median(top) <= 0.25, top
    assert np.median(moving) >= 0.5, moving
    assert np.median(top_literal) > np.median(top) + 0.1, (top, top_literal)


def _mass_ratios(params, seed):
    states, params, rate = _clip(params, np.random.default_rng(seed), 240)
    keep, expected, ratios = 1.0 - params.density_dissipation * params.dt, 0.0, []
    for s in states:
        expected = (expected + rate) * keep
        ratios.append(float(s.density.sum(dtype=np.float64)) / expected)
    return np.asarray(ratios)


@pytest.mark.parametrize("physics", ["learnable", "paper-literal"])
def test_density_advection_neither_gains_nor_loses_mass(physics):
    # mass / (emitted - dissipated) over a paper-length clip (240 frames): within 2 % (here: round-off)
    # in every frame; the uncorrected MacCormack advection drifts by more than that.
    worst, worst_uncorrected = 0.0, 0.0
    for seed in range(3):
        params = random_scene_params(np.random.default_rng(seed), 48, 48, physics=physics)
        worst = max(worst, float(np.abs(_mass_ratios(params, seed) - 1.0).max()))
        raw = _mass_ratios(params.replace(conserve_mass=False), seed)
        worst_uncorrected = max(worst_uncorrected, float(np.abs(raw - 1.0).max()))
    assert worst <= 1e-4
    assert worst_uncorrected > 0.02
