"""Seconds per video of each evaluation metric at 64x64x16 and 384x384x17 (random-init backbones: timing only).

Run: python benchmarks/bench_eval.py [--repeats 3]
The backbones are random-init (no real weights on our machines): the numbers time the
computation only; they are not FVD or LPIPS values. Each cell: the fastest of `--repeats`
wall-clock times per video, and the fastest process CPU time (all threads).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from smoke_video.eval.frechet import frechet_distance_from_features, frechet_distance_lowrank
from smoke_video.eval.i3d import I3DFeatureExtractor
from smoke_video.eval.lpips import LPIPSAlex
from smoke_video.eval.physics import video_physics
from smoke_video.eval.psnr_ssim import psnr_video, ssim_video


SIZES = ((64, 16), (384, 17))  # (pixels, frames)


def _video(rng: np.random.Generator, size: int, frames: int) -> np.ndarray:
    """A moving textured blob (F, H, W, 3) in [0, 1]."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    out = []
    for t in range(frames):
        blob = np.exp(-((yy - 0.5 + 0.01 * t) ** 2 + (xx - 0.5) ** 2) / 0.02)
        out.append(blob * (0.8 + 0.2 * np.sin(40 * xx + t)))
    video = np.clip(np.stack(out)[..., None] + 0.02 * rng.standard_normal((frames, size, size, 1)), 0, 1)
    return np.repeat(video, 3, axis=-1).astype(np.float32)


def _time(fn, repeats: int) -> tuple[float, float]:
    """Fastest wall seconds and fastest process CPU seconds (all threads) of `fn` over `repeats` calls after a warm-up.

    The minimum, as in `timeit`: on a shared machine other jobs only ever add time.
    """
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.min(wall)), float(np.min(cpu))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    lpips = LPIPSAlex.random(torch.Generator().manual_seed(0))
    i3d = I3DFeatureExtractor.random(seed=0)  # full-size network, standard 224 px, 16-frame preprocessing
    print(
        f"# bench_eval: torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}, load avg {os.getloadavg()[0]:.1f}"
    )
    print("# random-init backbones: timing only, not metric values")
    print(
        "| video | PSNR | SSIM | LPIPS[random-AlexNet] | I3D features[random-I3D] (FVD) | physics (DIS flow + div + flicker + motion vs ψ) |"
    )
    print("|---|---|---|---|---|---|")
    for size, frames in SIZES:
        pred, ref = _video(rng, size, frames), _video(rng, size, frames)
        p = torch.from_numpy(pred).permute(0, 3, 1, 2)  # (F, 3, H, W)
        r = torch.from_numpy(ref).permute(0, 3, 1, 2)
        psi = rng.standard_normal((size // 2, size // 2)).astype(np.float32)[None]
        row = [
            _time(lambda: psnr_video(p, r), args.repeats),
            _time(lambda: ssim_video(p, r), args.repeats),
            _time(lambda: lpips.distance(p, r), args.repeats),
            _time(lambda: i3d(p), args.repeats),
            _time(lambda: video_physics(pred, psi), args.repeats),
        ]
        print(f"| {size}x{size}x{frames} | " + " | ".join(f"{w:.4f} s (cpu {c:.4f})" for w, c in row) + " |")
    print()
    for n in (100, 580):
        feats = [rng.standard_normal((n, 400)) for _ in range(2)]
        w, c = _time(lambda: frechet_distance_from_features(*feats), args.repeats)
        print(f"Fréchet distance (scipy sqrtm), {n} vs {n} videos x 400 features: {w:.3f} s (cpu {c:.3f}) per method")
        w, c = _time(lambda: frechet_distance_lowrank(*feats), args.repeats)
        print(f"  one bootstrap resample (exact low-rank form): {w:.3f} s (cpu {c:.3f})")
    print(f"# load avg {os.getloadavg()[0]:.1f} at end")


if __name__ == "__main__":
    main()
