"""What a dataset preset's clips contain: lid layers, motion in the smoke, small-scale energy, mass.

For each scene of a preset (the same seeds and parameters `build-dataset` uses; no rendering) it
simulates to `clip_end` and measures, per stored frame:

- top-band fraction: smoke mass in the top 15 % of the box rows / all smoke mass (a clip whose smoke
  sits under the lid has a value near 1; smoke spread evenly has 0.15);
- speed in the smoke: density-weighted mean |u| in box heights per 100 time units (a size-independent
  speed; 1.0 = the smoke crosses the box in 100 steps);
- small-scale energy: fraction of the velocity energy (DCT-II spectrum of the cell-centred u, v) at
  wavelengths under 4 cells (|k| > N/2);
- mass ratio: smoke mass / (emitted - dissipated mass) (1 for exact advection).

    python benchmarks/bench_data.py --preset tiny --scenes 24
    python benchmarks/bench_data.py --preset paper --scenes 24 --frames 0 80 159 --set physics=paper-literal
    python benchmarks/bench_data.py --preset tiny --sim conserve_mass=false   # the advection's own mass error

Prints quantiles (min, 25 %, median, 75 %, max) across scenes for a few stored frames.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from smoke_video.sim.clip_stats import highband_fraction, smoke_speed, top_band_fraction


def scene_stats(cfg, index: int, sim_overrides: dict | None = None) -> dict[str, np.ndarray]:
    """Per stored frame statistics (F,) of scene `index` of a DatasetConfig (SimParams fields overridden)."""
    from smoke_video.sim.dataset_build import scene_seed, scene_setup
    from smoke_video.sim.grid import centred_velocity
    from smoke_video.sim.simulate import run_frames, warm_up
    from smoke_video.sim.step import substeps

    seed = scene_seed(cfg.seed, index)
    setup = scene_setup(
        seed, cfg.height, cfg.width, None if cfg.family == "random" else cfg.family, cfg.dt or None, cfg.physics
    )
    state, params, fields = warm_up(setup.params.replace(**(sim_overrides or {})), setup.sim_rng)
    out: dict[str, list[float]] = {"top": [], "speed": [], "highband": [], "mass": []}
    emitted = 0.0  # emitted minus dissipated mass, substep by substep as `step` does it
    coverage = float(fields.emission.sum(dtype=np.float64))
    previous = state
    for frame, state in enumerate(run_frames(state, params, fields, cfg.clip_end, cfg.steps_per_frame)):
        for _ in range(cfg.steps_per_frame):  # presets use 1 step per frame: `previous` is the state before it
            n = substeps(previous, params, params.dt)
            h = params.dt / n
            for _ in range(n):
                emitted = (emitted + params.source_rate * h * coverage) * (1.0 - params.density_dissipation * h)
        previous = state
        if frame < cfg.clip_start:
            continue
        uc, vc = centred_velocity(state.u, state.v)
        out["top"].append(top_band_fraction(state.density))
        out["speed"].append(smoke_speed(state.density, uc, vc))
        out["highband"].append(highband_fraction(uc, vc))
        out["mass"].append(float(state.density.sum(dtype=np.float64)) / emitted if emitted > 0 else 1.0)
    return {k: np.asarray(v) for k, v in out.items()}


def main() -> None:
    """Simulate a preset's scenes and print quantiles of the clip statistics across scenes."""
    from smoke_video.sim.dataset_config import preset_config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--scenes", type=int, default=24, help="first N scenes of the preset")
    ap.add_argument("--size", type=int, default=0, help="override the preset's grid size (0 = keep)")
    ap.add_argument(
        "--frames", type=int, nargs="+", default=None, help="stored frames to report (default first, mid, last)"
    )
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="DatasetConfig overrides")
    ap.add_argument("--sim", nargs="*", default=[], metavar="FIELD=VALUE", help="SimParams overrides (JSON values)")
    args = ap.parse_args()
    sim_overrides = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.sim)}
    overrides = {}
    for item in args.set:
        key, value = item.split("=", 1)
        overrides[key] = type(getattr(preset_config(args.preset), key))(value)
    if args.size:
        overrides |= {"height": args.size, "width": args.size}
    cfg = preset_config(args.preset, **overrides)
    frames = args.frames or [0, cfg.clip_length // 2, cfg.clip_length - 1]
    start = time.process_time()
    stats = [scene_stats(cfg, i, sim_overrides) for i in range(args.scenes)]
    print(
        f"preset {args.preset} {cfg.height}x{cfg.width} ({overrides or 'no overrides'}; SimParams {sim_overrides}), "
        f"{args.scenes} scenes, "
        f"stored frames {cfg.clip_start}-{cfg.clip_end - 1}; {time.process_time() - start:.0f} CPU-s, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    names = {
        "top": "top-band (15 %) mass fraction",
        "speed": "speed in smoke (box/100 steps)",
        "highband": "energy at < 4 cells",
        "mass": "mass / (emitted - dissipated)",
    }
    print("| quantity | stored frame | min | 25 % | median | 75 % | max | scenes >= 0.5 |")
    print("|---|---|---|---|---|---|---|---|")
    for key, name in names.items():
        for f in frames:
            col = np.array([s[key][f] for s in stats])
            q = np.quantile(col, [0, 0.25, 0.5, 0.75, 1.0])
            half = f"{int((col >= 0.5).sum())}/{len(col)}" if key == "top" else ""
            print(f"| {name} | {f} | " + " | ".join(f"{x:.4g}" for x in q) + f" | {half} |")
    clip_max = np.array([s["highband"].max() for s in stats])
    mass_max = np.array([np.abs(s["mass"] - 1).max() for s in stats])
    print(
        f"max over the clip and scenes: energy at < 4 cells {clip_max.max():.4g} (median of per-scene maxima "
        f"{np.median(clip_max):.4g}); |mass ratio - 1| {mass_max.max():.4g}"
    )


if __name__ == "__main__":
    main()
