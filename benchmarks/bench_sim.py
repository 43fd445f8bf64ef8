"""Simulator benchmark: steps/s at several grid sizes, split into advection / forces / projection /
derived fields (psi + streamline sketch per frame), and a like-for-like comparison with PhiFlow 3.4.

    python benchmarks/bench_sim.py                     # 128, 256, 384; PhiFlow if importable
    python benchmarks/bench_sim.py --sizes 64 128 --no-phiflow

Component table: medians of wall and CPU time of repeated calls on one warmed-up dataset scene
with every force on (buoyancy, jet, density-weighted wind, Perlin field, vorticity confinement,
damping, smoke decay, mass restoration).

PhiFlow table (PhiFlow is optional: `pip install -e ".[phiflow]"`: phiflow==3.4.0, phiml==1.15.1 —
1.16.x overflows for N >= 216): the same plume in both simulators — closed box, a disc inflow of
0.2 per step at (N/2, 0.1 N) with radius 0.05 N, buoyancy 0.1 per unit density, semi-Lagrangian
velocity, MacCormack smoke, pressure projection, dt = 1, no substeps — started from rest, both
warmed up for the same `--warmup` steps, then `--steps` consecutive steps timed (wall and CPU).
What still differs: PhiFlow projects with Solve('CG', 1e-3, rank_deficiency=0) (a 1e-3 residual),
ours with an exact DCT solve; ours also runs its NaN checks. A third column times ours on the
dataset scene (all forces, CFL substeps) after the same warm-up.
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
from smoke_video.sim.grid import centred_velocity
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


def _timed_steps(step_fn, state, steps: int) -> tuple[float, float, object]:
    """(wall, CPU) seconds per step over `steps` consecutive calls state = step_fn(state), and the last state."""
    c = time.process_time()
    t = time.perf_counter()
    for _ in range(steps):
        state = step_fn(state)
    return (time.perf_counter() - t) / steps, (time.process_time() - c) / steps, state


def plume_params(n: int):
    """Our SimParams for PhiFlow's plume: buoyancy only, one disc source, no confinement, drag, decay or substeps."""
    from smoke_video.sim.params import SimParams

    return SimParams(
        height=n,
        width=n,
        buoyancy=0.1,
        wind_strength=0.0,
        wind_density_weight=0.0,
        vorticity_eps=0.0,
        velocity_damping=0.0,
        density_dissipation=0.0,
        conserve_mass=False,
        sources=((n / 2, 0.1 * n, 0.05 * n),),
        source_rate=0.2,
        warmup_steps=0,
        max_substeps=1,
    )


def bench_ours_plume(n: int, warmup: int, steps: int) -> tuple[float, float, float]:
    """(wall, CPU, max |v| after warm-up in cells/step) per step of our simulator on PhiFlow's plume."""
    params = plume_params(n)
    state, params, fields = warm_up(params, np.random.default_rng(0))
    for _ in range(warmup):
        state = step(state, params, params.dt, fields)
    vmax = float(np.abs(np.stack(centred_velocity(state.u, state.v))).max())
    wall, cpu, _ = _timed_steps(lambda s: step(s, params, params.dt, fields), state, steps)
    return wall, cpu, vmax


def bench_ours_dataset_scene(n: int, warmup: int, steps: int) -> tuple[float, float, float]:
    """(wall, CPU, mean CFL substeps) per step of the dataset's 'noise' scene (all forces) after `warmup` steps."""
    params = random_scene_params(np.random.default_rng(0), n, n, family="noise", wind_density_weight=1.0)
    state, params, fields = warm_up(params.replace(warmup_steps=0), np.random.default_rng(1))
    for _ in range(warmup):
        state = step(state, params, params.dt, fields)
    counts = []

    def one(s):
        counts.append(substeps(s, params, params.dt))
        return step(s, params, params.dt, fields)

    wall, cpu, _ = _timed_steps(one, state, steps)
    return wall, cpu, float(np.mean(counts))


def bench_phiflow(n: int, warmup: int, steps: int) -> tuple[float, float, float] | None:
    """(wall, CPU, max |v| after warm-up) per step of PhiFlow 3.4's smoke plume (NumPy backend); None without PhiFlow."""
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

    def plume_step(state, dt=1.0):
        v, s, p = state
        s = advect.mac_cormack(s, v, dt) + inflow
        buoyancy = resample(s * (0, 0.1), to=v)
        v = advect.semi_lagrangian(v, v, dt) + buoyancy * dt
        v, p = fluid.make_incompressible(v, (), Solve("CG", 1e-3, rank_deficiency=0, x0=p))
        return v, s, p

    state = (velocity, smoke, None)
    for _ in range(warmup):
        state = plume_step(state)
    vmax = float(np.abs(state[0].at_centers().values.numpy("y,x,vector")).max())  # cell-centred, as ours below
    wall, cpu, _ = _timed_steps(plume_step, state, steps)
    return wall, cpu, vmax


def print_header(columns: str) -> None:
    """A Markdown table's header row ("a | b | c": its columns) and the separator row under it."""
    print(f"| {columns} |")
    print("|" + "---|" * (columns.count("|") + 1))


def main() -> None:
    """Time our simulator (and PhiFlow when importable) at each size; print the BENCHMARKS.md tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 384])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--spin-steps", type=int, default=60, help="steps with smoke before the component timings")
    ap.add_argument("--warmup", type=int, default=30, help="steps from rest before the PhiFlow comparison, both")
    ap.add_argument("--steps", type=int, default=5, help="timed consecutive steps in the PhiFlow comparison")
    ap.add_argument("--no-phiflow", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="numba threads for our kernels (dataset workers use 1)")
    args = ap.parse_args()
    set_threads(args.threads)

    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
        f"load average {os.getloadavg()[0]:.2f} at start; our kernels on {args.threads} thread(s); "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}"
    )
    results = {}
    print_header(
        "grid | step ms wall / CPU | steps/s wall / CPU | CFL substeps now / mean | advection ms | forces ms | "
        "projection ms | derived ms/frame (psi + sketch) | PCG projection + obstacle ms"
    )
    for n in args.sizes:
        r = bench_ours(n, args.repeats, args.spin_steps)
        results[n] = r
        wall, cpu = r["step"]
        keys = ("advection", "forces", "projection", "derived", "projection_cg")
        parts = " | ".join(f"{1e3 * r[k][0]:.2f} / {1e3 * r[k][1]:.2f}" for k in keys)
        print(
            f"| {n}^2 | {1e3 * wall:.2f} / {1e3 * cpu:.2f} | {1 / wall:.1f} / {1 / cpu:.1f} | "
            f"{r['substeps']} / {r['mean_substeps']:.2f} | {parts} |",
            flush=True,
        )
    if not args.no_phiflow:
        print(
            f"\nLike for like: the same plume, {args.warmup} warm-up steps from rest, then {args.steps} timed steps "
            "(seconds per step, wall / CPU)"
        )
        print_header(
            "grid | PhiFlow plume | ours, same plume | speed-up wall / CPU | max abs(v) after warm-up PhiFlow / ours "
            "| ours, dataset scene (all forces) | its CFL substeps | PhiFlow plume / ours all forces, CPU"
        )
        for n in args.sizes:
            phi = bench_phiflow(n, args.warmup, args.steps)
            if phi is None:
                print("PhiFlow not importable: like-for-like table skipped")
                break
            ours = bench_ours_plume(n, args.warmup, args.steps)
            full = bench_ours_dataset_scene(n, args.warmup, args.steps)
            print(
                f"| {n}^2 | {phi[0]:.4f} / {phi[1]:.4f} | {ours[0]:.4f} / {ours[1]:.4f} | "
                f"{phi[0] / ours[0]:.0f}x / {phi[1] / ours[1]:.0f}x | {phi[2]:.2f} / {ours[2]:.2f} | "
                f"{full[0]:.4f} / {full[1]:.4f} | {full[2]:.2f} | {phi[1] / full[1]:.0f}x |",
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
