"""Video model benchmark: tiny video vs diffusers' AnimateDiffPipeline (same weights, same run), SD1.5-sized step.

Run: python benchmarks/bench_video.py [--steps 5] [--repeats 5] [--threads N] [--skip-sd15]

Peak memory is the process's resident set size (RSS, from /proc/self/statm), sampled every 2 ms by a thread
while the measured call runs; reported as the peak and as the rise over the RSS just before the call.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import threading
import time
from collections.abc import Callable

import torch

from smoke_video.threads import set_torch_threads


def _rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def measure(fn: Callable[[], object]) -> tuple[float, int, int]:
    """Run `fn` once: (seconds, peak RSS bytes, peak RSS rise over the start in bytes)."""
    gc.collect()
    start_rss = _rss_bytes()
    peak = [start_rss]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _rss_bytes())
            time.sleep(0.002)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    fn()
    seconds = time.perf_counter() - t0
    done.set()
    sampler.join()
    peak[0] = max(peak[0], _rss_bytes())
    return seconds, peak[0], peak[0] - start_rss


def bench_tiny(steps: int, repeats: int) -> None:
    """One 16-frame 64x64 video, ours vs AnimateDiffPipeline, interleaved runs, median time."""
    from diffusers import AnimateDiffPipeline

    from smoke_video.pipelines.components import build_stage_components, build_video_base
    from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline

    parts = build_stage_components("video", "tiny", seed=0)
    unet2d, motion_adapter = build_video_base("tiny", seed=0)  # the same base weights as parts["unet"]
    ours = MotionControlVideoPipeline(**parts)
    reference = AnimateDiffPipeline(
        vae=parts["vae"],
        text_encoder=parts["text_encoder"],
        tokenizer=parts["tokenizer"],
        unet=unet2d,
        motion_adapter=motion_adapter,
        scheduler=parts["scheduler"],
    )
    for p in (ours, reference):
        p.set_progress_bar_config(disable=True)
    frames, size, prompt = 16, 64, "thick white smoke, black background"
    g = torch.Generator().manual_seed(0)
    first_frame, psi = torch.rand(1, 3, size, size, generator=g), torch.rand(1, 3, frames, size, size, generator=g)
    common = {"num_frames": frames, "num_inference_steps": steps, "guidance_scale": 7.5, "output_type": "np"}

    def run_ours() -> object:
        return ours(prompt, first_frame, psi, generator=torch.Generator().manual_seed(0), **common)

    def run_reference() -> object:
        return reference(prompt, height=size, width=size, generator=torch.Generator().manual_seed(0), **common)

    results: dict[str, list[tuple[float, int, int]]] = {"ours": [], "animatediff": []}
    run_ours(), run_reference()  # warm-up
    for _ in range(repeats):
        results["ours"].append(measure(run_ours))
        results["animatediff"].append(measure(run_reference))
    med = {k: statistics.median(r[0] for r in v) for k, v in results.items()}
    print(f"tiny preset: 1 video, {frames} frames, {size}x{size}, {steps} DDIM steps, CFG 7.5, {repeats} runs each")
    print("| pipeline | median s | min s | peak RSS MiB | RSS rise MiB |")
    print("|---|---|---|---|---|")
    for name, label in (("ours", "MotionControlVideoPipeline"), ("animatediff", "diffusers AnimateDiffPipeline")):
        r = results[name]
        print(
            f"| {label} | {med[name]:.2f} | {min(x[0] for x in r):.2f} | {max(x[1] for x in r) / 2**20:.0f} | "
            f"{max(x[2] for x in r) / 2**20:.0f} |"
        )
    print(f"ratio ours / AnimateDiff (median time): {med['ours'] / med['animatediff']:.3f} (goal <= 1.15)")


def bench_sd15(frames: int, size: int) -> None:
    """One denoising step (one U-Net evaluation, batch 1) + the OMCM at SD1.5 size, random weights."""
    from accelerate import init_empty_weights
    from diffusers import MotionAdapter, UNet2DConditionModel

    from smoke_video.models import motion_control_adapter as omcm
    from smoke_video.models import unet_motion_control as video
    from smoke_video.pipelines.presets import sd15_config

    config = sd15_config()

    available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    need = 10 * 2**30  # 5.6 GB fp32 weights + activations at 384x384x17: peak RSS measured 7.9 GiB here
    if available < need:
        print(f"SD1.5-sized step skipped: {available / 2**30:.1f} GiB RAM free, about {need / 2**30:.0f} GiB needed")
        return
    with init_empty_weights():  # only the configs are used
        unet2d = UNet2DConditionModel(**config["unet"]["unet2d"])
        motion_adapter = MotionAdapter(**config["unet"]["motion_adapter"])
    torch.manual_seed(0)
    unet = video.UNetMotionControlModel.from_unet2d(unet2d, motion_adapter, load_weights=False).eval()
    adapter = omcm.MotionControlAdapter(**config["motion_control_adapter"]).eval()
    params = sum(p.numel() for p in unet.parameters()) + sum(p.numel() for p in adapter.parameters())
    g = torch.Generator().manual_seed(0)
    h = size // 8
    latents = torch.randn(1, 4, frames, h, h, generator=g)  # (B, C, F, h, w)
    first = torch.randn(1, 4, h, h, generator=g)
    text = torch.randn(frames, 77, 768, generator=g)  # (B * F, L, D)
    psi = torch.rand(1, 3, frames, size, size, generator=g)

    def step() -> object:
        with torch.no_grad():
            features = adapter(psi)
            return unet(latents, 999, text, first_frame_latents=first, motion_control_features=features).sample

    seconds, peak, rise = measure(step)
    print(f"SD1.5-sized video model ({params / 1e6:.0f} M parameters, fp32), {size}x{size} x {frames} frames:")
    print(f"one denoising step (OMCM + one U-Net evaluation, batch 1, no CFG): {seconds:.1f} s, "
          f"peak RSS {peak / 2**30:.2f} GiB (rise {rise / 2**30:.2f} GiB)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5, help="DDIM steps of the tiny video")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per pipeline (after one warm-up)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--skip-sd15", action="store_true", help="skip the SD1.5-sized step")
    args = parser.parse_args()
    if args.threads is not None:
        set_torch_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    bench_tiny(args.steps, args.repeats)
    if not args.skip_sd15:
        bench_sd15(frames=17, size=384)


if __name__ == "__main__":
    main()
