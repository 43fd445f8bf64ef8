"""Hours to build the paper dataset preset on this machine, measured on a slice and extrapolated.

The slice is a shard of the *paper* config itself (`--shard 0/N` with N = 580 / scenes), so
every measured scene is one the full build would make, at 384^2 with the full frame count
(warm-up + 240 simulated frames, 160 stored with all derived fields). It runs with `--workers`
processes after a small warm-up build (numba kernels compile once and are cached on disk).
Output: a Markdown block for BENCHMARKS.md.

    python benchmarks/bench_dataset.py --scenes 4 --workers 2
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    """Build a shard of the paper preset, extrapolate to the full preset, print a BENCHMARKS.md block."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4, help="scenes in the measured slice (default 4)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--out", default=None, help="where to build the slice (default: a temporary directory)")
    args = parser.parse_args()

    from smoke_video.sim.dataset_build import build_dataset
    from smoke_video.sim.dataset_config import preset_config
    from smoke_video.sim.params import SimParams

    paper = preset_config("paper")
    if not 1 <= args.scenes <= paper.n_scenes or paper.n_scenes % args.scenes:
        raise SystemExit(f"--scenes: expected a divisor of {paper.n_scenes}, got {args.scenes}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_")) if args.out is None else Path(args.out)
    try:
        warm = preset_config("tiny", n_scenes=args.workers, height=32, width=32)
        build_dataset(warm, tmp / "warmup", workers=args.workers, progress=False)  # compile + cache kernels

        n_shards = paper.n_scenes // args.scenes
        start = time.perf_counter()
        result = build_dataset(paper, tmp / "paper", workers=args.workers, shard=(0, n_shards), progress=True)
        wall = time.perf_counter() - start
        scene_bytes = sum(p.stat().st_size for p in (tmp / "paper" / "scenes").rglob("*") if p.is_file())
    finally:
        if args.out is None:
            shutil.rmtree(tmp, ignore_errors=True)

    per_scene = paper.n_scenes / result.built
    hours = wall * per_scene / 3600.0
    wall_s, cpu_s = result.stage_seconds, result.stage_cpu_seconds
    cpu_total = sum(cpu_s.values())
    # An idle machine keeps every worker busy: CPU seconds / workers is the wall time the pool would need.
    hours_cpu = cpu_total * per_scene / min(args.workers, os.cpu_count() or 1) / 3600.0
    frames = result.built * paper.clip_length
    steps = result.built * (SimParams().warmup_steps + paper.clip_end * paper.steps_per_frame)
    load = os.getloadavg()[0]
    print(f"- machine: {platform.machine()}, {os.cpu_count()} cores, 1-min load average {load:.1f} at the end")
    print(
        f"- slice: {result.built} paper scenes (shard 0/{n_shards}) at {paper.height}x{paper.width}, "
        f"warm-up + {paper.clip_end} simulated frames, {paper.clip_length} stored, `--workers {args.workers}`: "
        f"{wall:.1f} s wall"
    )
    print(f"- **paper preset ({paper.n_scenes} scenes): {hours:.2f} h wall extrapolated** (goal <= 1 h)")
    print(
        f"- from CPU time ({cpu_total:.1f} CPU-s in the workers; what an otherwise idle machine would take): "
        f"{hours_cpu:.2f} h; simulator {steps * 1.0 / max(cpu_s.get('simulate', 1e-9), 1e-9):.1f} steps/s per core"
    )
    size = scene_bytes / result.built
    print(f"- disk: {size / 2**20:.1f} MiB per scene -> {size * paper.n_scenes / 2**30:.1f} GiB for the preset")
    print("")
    print("| stage | wall s | CPU s | CPU share | CPU ms per stored frame |")
    print("|---|---|---|---|---|")
    for stage, t in sorted(cpu_s.items(), key=lambda kv: -kv[1]):
        print(f"| {stage} | {wall_s[stage]:.1f} | {t:.1f} | {100 * t / cpu_total:.1f} % | {1000 * t / frames:.1f} |")


if __name__ == "__main__":
    main()
