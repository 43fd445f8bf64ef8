"""Simulator benchmark: steps/s at several grid sizes, split into advection / forces / projection /
derived fields (psi + streamline sketch per frame), and PhiFlow 3.4's smoke plume in the same run.

    python benchmarks/bench_sim.py                     # 128, 256, 384; PhiFlow if importable
    python benchmarks/bench_sim.py --sizes 64 128 --no-phiflow

PhiFlow is optional (`pip install -e ".[phiflow]"`: phiflow==3.4.0, phiml==1.15.1 — 1.16.x
overflows for N >= 216); its plume runs in a closed box with Solve('CG', 1e-3, rank_deficiency=0).
Timings are medians of wall and CPU time of repeated calls on one warmed-up scene with every force on
(buoyancy, jet, density-weighted wind, Perlin field, vorticity confinement, damping).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np

from smoke_video.sim.frame import frame_fields
from smoke_video.sim.kernels import add_forces_fast, advect_maccormack_fast, advect_velocity_fast, set_threads
from smoke_video.sim.project import project_cg, project_direct
from smoke_video.sim.scene import random_scene_params
from smoke_video.sim.simulate import warm_up
from smoke_video.sim.sources import emit
from smoke_video.sim.step import step, substeps
from smoke_video.sim.streamlines import streamline_sketch


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(median wall, median CPU) seconds of `fn()` over `repeats` calls after one warm-up call.

    Our simulator is single-threaded, so its CPU time is what a call costs on an idle core even
    when other jobs share the machine (wall time then also counts waiting for a core).
    """
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        c = time.process_time()
        t = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return statistics.median(walls), statistics.median(cpus)


def bench_ours(n: int, repeats: int, spin_steps: int) -> dict:
    """Time one 'noise'-family scene (all forces on) at n x n after `spin_steps` steps with smoke."""
    params = random_scene_params(np.random.default_rng(0), n, n, family="noise", wind_density_weight=1.0)
    state, params, fields = warm_up(params, np.random.default_rng(1))
    for _ in range(spin_steps):
        state = step(state, params, params.dt, fields)
    dt = params.dt
    wind = (
        params.wind_density_weight * params.wind_strength * np.cos(params.wind_angle),
        params.wind_density_weight * params.wind_strength * np.sin(params.wind_angle),
    )
    keep = 1.0 - params.velocity_damping * dt

    def advection():
        advect_velocity_fast(state.u, state.v, dt)
        advect_maccormack_fast(state.density, state.u, state.v, dt)

    def forces():
        rho = emit(state.density, fields.emission, params.source_rate, dt)
        u, v = state.u.copy(), state.v.copy()
        add_forces_fast(
            u, v, rho, fields.force_u, fields.force_v, params.buoyancy, wind, params.vorticity_eps, dt, keep
        )

    def derived():
        ff = frame_fields(state)
        streamline_sketch(ff.u, ff.v, out_size=(n, n))

    out = {"n": n, "substeps": substeps(state, params, dt)}
    out["step"] = timed(lambda: step(state, params, dt, fields), repeats)
    out["advection"] = timed(advection, repeats)
    out["forces"] = timed(forces, repeats)
    out["projection"] = timed(lambda: project_direct(state.u, state.v), repeats)
    solid = np.zeros((n, n), bool)
    solid[n // 2 : n // 2 + n // 16, n // 4 : n // 2] = True  # a shelf: the obstacle (PCG) path
    out["projection_cg"] = timed(lambda: project_cg(state.u, state.v, solid), max(repeats // 5, 3))
    out["derived"] = timed(derived, max(repeats // 2, 3))
    # CFL substeps over a stretch of the scene (the timed step uses the current count)
    counts = []
    s = state
    for _ in range(20):
        counts.append(substeps(s, params, dt))
        s = step(s, params, dt, fields)
    out["mean_substeps"] = float(np.mean(counts))
    return out


def bench_phiflow(n: int, steps: int) -> tuple[float, float] | None:
    """(wall, CPU) seconds per step of PhiFlow 3.4's smoke plume (NumPy backend) at n x n; None without PhiFlow."""
    try:
        from phi.flow import (
            ZERO_GRADIENT,
            Box,
            CenteredGrid,
            Solve,
            Sphere,
            StaggeredGrid,
            advect,
            fluid,
            resample,
        )
    except ImportError:
        return None
    bounds = Box(x=n, y=n)
    smoke = CenteredGrid(0, ZERO_GRADIENT, x=n, y=n, bounds=bounds)
    velocity = StaggeredGrid(0, 0, x=n, y=n, bounds=bounds)  # zero velocity at the walls: closed box
    inflow = 0.2 * resample(Sphere(x=n / 2, y=0.1 * n, radius=0.05 * n), to=smoke, soft=True)
    pressure = None

    def plume_step(v, s, p, dt=1.0):
        s = advect.mac_cormack(s, v, dt) + inflow
        buoyancy = resample(s * (0, 0.1), to=v)
        v = advect.semi_lagrangian(v, v, dt) + buoyancy * dt
        v, p = fluid.make_incompressible(v, (), Solve("CG", 1e-3, rank_deficiency=0, x0=p))
        return v, s, p

    for _ in range(2):
        velocity, smoke, pressure = plume_step(velocity, smoke, pressure)
    c = time.process_time()
    t = time.perf_counter()
    for _ in range(steps):
        velocity, smoke, pressure = plume_step(velocity, smoke, pressure)
    return (time.perf_counter() - t) / steps, (time.process_time() - c) / steps


def main() -> None:
    """Time our simulator (and PhiFlow when importable) at each size; print the BENCHMARKS.md table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 384])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--spin-steps", type=int, default=60, help="steps with smoke before timing")
    ap.add_argument("--phiflow-steps", type=int, default=4)
    ap.add_argument("--no-phiflow", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="numba threads for our kernels (dataset workers use 1)")
    args = ap.parse_args()
    set_threads(args.threads)

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"load average {os.getloadavg()[0]:.2f} at start; our kernels on {args.threads} thread(s)"
    )
    results = {}
    print(
        "| grid | step ms wall / CPU | steps/s wall / CPU | CFL substeps now / mean | advection ms | forces ms | "
        "projection ms | derived ms/frame (psi + sketch) | PCG projection + obstacle ms | PhiFlow-CG s/step wall / CPU | "
        "speed-up wall / CPU |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        r = bench_ours(n, args.repeats, args.spin_steps)
        results[n] = r
        phi = None if args.no_phiflow else bench_phiflow(n, args.phiflow_steps)
        wall, cpu = r["step"]
        phi_txt = "n/a" if phi is None else f"{phi[0]:.3f} / {phi[1]:.3f}"
        ratio = "n/a" if phi is None else f"{phi[0] / wall:.0f}x / {phi[1] / cpu:.0f}x"
        keys = ("advection", "forces", "projection", "derived", "projection_cg")
        parts = " | ".join(f"{1e3 * r[k][0]:.2f} / {1e3 * r[k][1]:.2f}" for k in keys)
        print(
            f"| {n}^2 | {1e3 * wall:.2f} / {1e3 * cpu:.2f} | {1 / wall:.1f} / {1 / cpu:.1f} | "
            f"{r['substeps']} / {r['mean_substeps']:.2f} | {parts} | {phi_txt} | {ratio} |",
            flush=True,
        )
    print(f"load average {os.getloadavg()[0]:.2f} at end")
    if 384 in results:
        r = results[384]
        warmup = 40  # SimParams.warmup_steps default
        for frames, derived_frames, label in (
            (320, 320, "derived fields for all 320 frames"),
            (240, 160, "simulate to frame 240, derived fields for frames 80-240"),
        ):
            cpu_s = 580 * ((warmup + frames) * r["step"][1] + derived_frames * r["derived"][1])
            print(
                f"paper preset, simulator + derived fields only ({label}): {cpu_s / 3600:.2f} CPU-hours "
                f"= {cpu_s / 7200:.2f} h on 2 worker processes (rendering and file I/O not included)"
            )
    print(
        "advection = velocity (RK2 semi-Lagrangian) + density (MacCormack) for one substep; forces = emission + "
        "all forces for one substep; projection = DCT solve + gradient (PCG: float64 PCG with the DCT preconditioner "
        "around a shelf obstacle, used only when a scene has obstacles); a step = CFL substeps x (all of them) + "
        "NaN checks. Component columns are wall / CPU ms."
    )


if __name__ == "__main__":
    main()
