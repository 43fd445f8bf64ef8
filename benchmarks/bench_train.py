"""Optimizer steps per second of each of the stage training scripts, one process, one thread (--threads 1).

Each script runs twice as a child process, for a short and a long run; the difference of the two runs' CPU time
(user + system, which other load on the machine barely changes) divided by the difference of their steps is the
cost of one step, so start-up, latent caching and the final validation cancel out. `cpu it/s` = 1 / that cost is
what one uncontended core reaches; `wall it/s` is measured from the long run's train_log.jsonl (steps 2 -> last)
and depends on the machine's load. The autoencoders run first (their finals feed the LDM and image U-Net runs),
the image U-Net's final is the style LoRA's base. Output: a Markdown block for BENCHMARKS.md.

    python benchmarks/bench_train.py [--data DATA]   # default: builds the tiny preset (24 scenes, 64²) first
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


# (name, module, extra arguments, batch, short steps, long steps)
RUNS = [
    ("autoencoder psi", "train_autoencoder", ["--target", "psi"], 16, 3, 33),
    ("autoencoder sketch", "train_autoencoder", ["--target", "sketch"], 16, 3, 33),
    ("autoencoder masked_sketch", "train_autoencoder", ["--target", "masked_sketch"], 16, 3, 33),
    ("autoencoder frame", "train_autoencoder", ["--target", "frame"], 16, 3, 33),
    (
        "sketch LDM stream",
        "train_stream_ldm",
        ["--vae", "{psi}", "--cond_vae", "{sketch}"],
        32,
        5,
        105,
    ),
    (
        "sketch LDM first_frame",
        "train_first_frame_ldm",
        ["--vae", "{frame}", "--cond_vae", "{masked_sketch}"],
        32,
        5,
        105,
    ),
    ("image U-Net", "train_image_unet", ["--vae", "{frame}"], 32, 3, 33),
    (
        "style LoRA",
        "train_style_lora",
        ["--pipeline", "{image_unet}", "--images", "{style}", "--trigger", "sks"],
        4,
        3,
        43,
    ),
]


def child_cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(module: str, argv: list[str], env: dict) -> float:
    """CPU seconds of one child run of `python -m smoke_video.train.<module> ARGV`."""
    before = child_cpu_seconds()
    subprocess.run([sys.executable, "-m", f"smoke_video.train.{module}", *argv], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    return child_cpu_seconds() - before


def wall_rate(log: Path) -> float:
    records = [json.loads(line) for line in log.read_text().splitlines()]
    return (records[-1]["step"] - records[1]["step"]) / (records[-1]["wall"] - records[1]["wall"])


def write_style_images(data: str, folder: Path, n: int = 4) -> None:
    """A few frames of the dataset as PNGs (the LoRA's speed does not depend on what they show)."""
    import numpy as np
    import PIL.Image

    from smoke_video.sim.dataset_reader import SmokeDataset

    frames = SmokeDataset(data, "masked_sketch_to_frame", "train")
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        image = ((frames[i * 7 % len(frames)]["first_frame"].permute(1, 2, 0).numpy() + 1) * 127.5).round()
        PIL.Image.fromarray(image.clip(0, 255).astype(np.uint8)).save(folder / f"style_{i}.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="a built dataset [the tiny preset, built into --out]")
    parser.add_argument("--model_preset", default="tiny")
    parser.add_argument("--out", default=None, help="work folder (default: a temporary directory)")
    args = parser.parse_args()
    work = Path(args.out or tempfile.mkdtemp(prefix="bench_train_"))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    if args.data is None:
        from smoke_video.sim.dataset_build import build_dataset
        from smoke_video.sim.dataset_config import preset_config

        args.data = str(work / "data")
        build_dataset(preset_config("tiny"), args.data, progress=False)
    finals = {"style": str(work / "style")}
    write_style_images(args.data, work / "style")
    rows = []
    for name, module, extra, batch, short, long in RUNS:
        extra = [a.format(**finals) for a in extra]
        cpu = {}
        for steps in (short, long):
            out = work / f"{name.replace(' ', '_')}_{steps}"
            argv = ["--output_dir", str(out), "--model_preset", args.model_preset, "--threads", "1"]
            argv += ["--train_batch_size", str(batch), "--max_train_steps", str(steps)]
            argv += ["--checkpointing_steps", "1000000", "--validation_steps", "1000000", *extra]
            if module != "train_style_lora":
                argv += ["--data", args.data]
            cpu[steps] = run(module, argv, env)
        rate_cpu = (long - short) / (cpu[long] - cpu[short])
        rows.append((name, batch, rate_cpu, wall_rate(out / "train_log.jsonl")))
        if module == "train_autoencoder":
            finals[extra[1]] = str(out / "final")  # keyed by --target
        elif module == "train_image_unet":
            finals["image_unet"] = str(out / "final")
    load = os.getloadavg()
    print(f"### Training scripts, steps per second ({time.strftime('%Y-%m-%d')}, preset {args.model_preset})\n")
    print(f"Machine: {platform.machine()}, {os.cpu_count()} cores, load average {load[0]:.1f} during the run;")
    print("one process, --threads 1, OMP_NUM_THREADS=1. Data: " + args.data + "\n")
    print("| script | batch | cpu it/s (one uncontended core) | wall it/s (this load) |")
    print("|---|---|---|---|")
    for name, batch, rate_cpu, rate_wall in rows:
        print(f"| {name} | {batch} | {rate_cpu:.1f} | {rate_wall:.1f} |")


if __name__ == "__main__":
    main()
