"""Forces: Perlin noise, buoyancy, the jet, vorticity confinement (eq. 3.13)."""

import math

import numpy as np

from smoke_video.sim.analytic import taylor_green_psi
from smoke_video.sim.forces import buoyancy_force, jet_profile, static_force, vorticity_confinement
from smoke_video.sim.noise import perlin
from smoke_video.sim.params import SimParams
from smoke_video.sim.state import SmokeState
from smoke_video.sim.step import SceneFields, step
from smoke_video.sim.stream_function import velocity_from_stream


def test_perlin_is_seeded_normalised_and_smooth():
    a = perlin(64, 96, 16.0, np.random.default_rng(3), octaves=1)
    b = perlin(64, 96, 16.0, np.random.default_rng(3), octaves=1)
    c = perlin(64, 96, 16.0, np.random.default_rng(4), octaves=1)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    assert math.isclose(np.abs(a).max(), 1.0)
    assert np.abs(np.diff(a, axis=1)).max() < 0.3  # smooth on the scale of a cell
    # a longer period has less small-scale energy
    long = perlin(64, 96, 48.0, np.random.default_rng(3), octaves=1)
    assert np.abs(np.diff(long, axis=1)).mean() < np.abs(np.diff(a, axis=1)).mean()


def test_buoyancy_pushes_up_where_the_smoke_is():
    rho = np.zeros((16, 16), np.float32)
    rho[4:8, 4:8] = 1.0
    fv = buoyancy_force(rho, 0.5)
    assert fv.shape == (15, 16)
    assert fv[5, 5] == 0.5 and fv[12, 12] == 0.0


def test_jet_peaks_on_its_axis_and_points_along_it():
    prof = jet_profile(64, 64, math.pi / 2, 0.1, 0.0)  # vertical jet through the centre
    assert prof[:, 31].min() > 0.9 and prof[:, 0].max() < 1e-3
    params = SimParams(height=64, width=64, wind_angle=math.pi / 2, wind_strength=0.02, wind_width=0.1)
    fu, fv = static_force(params)
    assert np.abs(fu).max() < 1e-9 and fv.max() > 0.019


def test_vorticity_confinement_keeps_a_vortex_spinning():
    n = 48
    u0, v0 = velocity_from_stream(taylor_green_psi(n, 1.0).astype(np.float32))
    state0 = SmokeState(u=u0, v=v0, density=np.zeros((n, n), np.float32))

    def energy_after(eps):
        params = SimParams(height=n, width=n, buoyancy=0.0, wind_strength=0.0, vorticity_eps=eps, warmup_steps=0)
        s = state0
        for _ in range(30):
            s = step(s, params, 1.0, SceneFields())
        return float((s.u**2).sum() + (s.v**2).sum())

    assert energy_after(0.2) > energy_after(0.0)
    fu, fv = vorticity_confinement(u0, v0, 0.2)
    assert fu.shape == (n, n - 1) and fv.shape == (n - 1, n) and np.abs(fu).max() > 0


def test_vorticity_confinement_spins_a_vortex_core_up_without_pushing_it_out():
    # Gaussian psi: a counter-clockwise core (omega > 0 for r < sqrt(40)); N = grad|w| / |grad|w|| points
    # inwards there, so f = eps (N x w) is tangential and along the rotation (Fedkiw et al. 2001)
    n = 48
    x = np.arange(n + 1) - n / 2
    u, v = velocity_from_stream(np.exp(-(x[None, :] ** 2 + x[:, None] ** 2) / 40.0).astype(np.float32))
    fu, fv = vorticity_confinement(u, v, 0.2)
    xu, yu = np.meshgrid(np.arange(1, n) - n / 2, np.arange(n) + 0.5 - n / 2)  # interior u faces (H, W-1)
    xv, yv = np.meshgrid(np.arange(n) + 0.5 - n / 2, np.arange(1, n) - n / 2)  # interior v faces (H-1, W)
    cu, cv = np.hypot(xu, yu) < 4, np.hypot(xv, yv) < 4
    tangential = (-yu * fu)[cu].sum() + (xv * fv)[cv].sum()
    radial = (xu * fu)[cu].sum() + (yv * fv)[cv].sum()
    assert tangential > 0.5 and abs(radial) < 1e-3 * tangential


def test_density_weighted_wind_carries_the_smoke_along_its_direction():
    from smoke_video.sim.simulate import simulate

    n = 32
    x = np.arange(n) + 0.5

    def centroid(angle):
        params = SimParams(
            height=n,
            width=n,
            buoyancy=0.0,
            vorticity_eps=0.0,
            wind_angle=angle,
            wind_strength=0.02,
            wind_offset=10.0,  # the jet band lies far outside the box: only the density-weighted part acts
            wind_density_weight=5.0,
            warmup_steps=5,
            sources=((16.0, 16.0, 3.0),),
            source_rate=0.2,
        )
        d = list(simulate(params, np.random.default_rng(0), 25))[-1].density  # y-up (H, W)
        return (d.sum(0) * x).sum() / d.sum(), (d.sum(1) * x).sum() / d.sum()

    right, left, up = centroid(0.0), centroid(math.pi), centroid(math.pi / 2)
    assert right[0] > 20 and abs(right[1] - 16) < 1
    assert left[0] < 12 and abs(left[1] - 16) < 1
    assert up[1] > 20 and abs(up[0] - 16) < 1
