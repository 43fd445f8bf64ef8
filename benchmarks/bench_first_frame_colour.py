"""Does the first-frame stage keep the prompt's colours? Its autoencoder's round trip and its samples, per sampler.

    python benchmarks/bench_first_frame_colour.py --stage smoke_video/pretrained/smoke-cpu --data data/cpu \
        --n 60 --seeds 0 1 --sampler DDPMScheduler:100:1.5 --sampler DDIMScheduler:25:2

`--stage` is a `SketchToFirstFramePipeline` folder, or a `SmokeVideoPipeline` folder (its first-frame stage is
used). On `--n` test-split masked-sketch / first-frame pairs spread over the split (`eval.quality_samples`), with the
classifier of `eval/colour_match.py`: the share of true first frames showing the prompt's smoke colour (the
ceiling), of their autoencoder round trips (posterior mode, as the LDM's targets), and of the stage's samples for
each `--sampler SCHEDULER:STEPS:GUIDANCE` (any diffusers scheduler class, built from the stage's scheduler config)
and seed. Prints a Markdown table and, with `--out`, writes it as JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

import diffusers
import numpy as np
import torch

from smoke_video.atomic import atomic_write_text
from smoke_video.eval.colour_match import classify_frame, prompt_colours
from smoke_video.eval.quality_samples import load_samples
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_sketch_to_first_frame import (
    DEFAULT_NUM_INFERENCE_STEPS,
    SketchToFirstFramePipeline,
)
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.threads import set_torch_threads


def parse_sampler(text: str) -> tuple[str, int, float]:
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected SCHEDULER:STEPS:GUIDANCE, got {text!r}")
    name, steps, guidance = parts
    if not isinstance(getattr(diffusers, name, None), type):
        raise argparse.ArgumentTypeError(f"expected a diffusers scheduler class name, got {name!r}")
    return name, int(steps), float(guidance)


def load_stage(folder: str) -> SketchToFirstFramePipeline:
    if not os.path.isfile(os.path.join(folder, "model_index.json")):
        raise SystemExit(f"--stage: expected a pipeline folder with model_index.json, got {folder!r}")
    with open(os.path.join(folder, "model_index.json"), encoding="utf-8") as f:
        index = json.load(f)
    name = index.get("_class_name")
    if (name[-1] if isinstance(name, list) else name) == "SmokeVideoPipeline":  # custom classes: [module, class]
        return SmokeVideoPipeline.from_pretrained(folder).first_frame_pipeline
    return SketchToFirstFramePipeline.from_pretrained(folder)


def unit_rgb_frames(x: torch.Tensor) -> np.ndarray:
    """(N, 3, H, W) in [-1, 1] -> (N, H, W, 3) in [0, 1]."""
    return unit_rgb(x).permute(0, 2, 3, 1).numpy()


def colour_ok(frames: np.ndarray, wanted: list[str]) -> list[bool]:
    return [classify_frame(f).smoke_colour == w for f, w in zip(frames, wanted)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", required=True, help="SketchToFirstFramePipeline or SmokeVideoPipeline folder")
    parser.add_argument("--data", required=True, help="dataset folder (its test split)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--n", type=int, default=60, help="pairs, spread over the split (default 60)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--sampler", type=parse_sampler, action="append", help="SCHEDULER:STEPS:GUIDANCE (repeat)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="write the results here as JSON")
    args = parser.parse_args(argv)
    set_torch_threads(args.threads)
    start = time.perf_counter()
    stage = load_stage(args.stage)
    stage.set_progress_bar_config(disable=True)
    samples = load_samples(args.data, "masked_sketch_to_frame", args.split, args.n)
    wanted = [prompt_colours(s["prompt"]).smoke_colour for s in samples]
    truth = torch.stack([s["first_frame"] for s in samples])
    with torch.no_grad():
        vae = stage.vae
        round_trip = torch.cat(
            [vae.decode(vae.encode(truth[i : i + 64]).latent_dist.mode()).sample for i in range(0, len(truth), 64)]
        )
        cond = stage.encode_condition(torch.stack([s["masked_sketch"] for s in samples]))
    rows = [
        {"what": "true first frames (ceiling)", "accuracy": float(np.mean(colour_ok(unit_rgb_frames(truth), wanted)))},
        {"what": "autoencoder round trip", "accuracy": float(np.mean(colour_ok(unit_rgb_frames(round_trip), wanted)))},
    ]
    own = type(stage.scheduler).__name__
    steps = stage.config.sampling_num_inference_steps or DEFAULT_NUM_INFERENCE_STEPS
    recorded = (own, steps, stage.config.sampling_guidance_scale)
    config = stage.scheduler.config
    for name, steps, guidance in args.sampler or [recorded]:
        stage.scheduler = getattr(diffusers, name).from_config(config)
        per_seed = []
        for seed in args.seeds:
            with torch.no_grad():
                images = stage(
                    prompt=[s["prompt"] for s in samples],
                    cond_latents=cond,
                    num_inference_steps=steps,
                    guidance_scale=guidance,
                    generator=torch.Generator().manual_seed(seed),
                    output_type="pt",
                ).images
            per_seed.append(float(np.mean(colour_ok(images.permute(0, 2, 3, 1).clamp(0, 1).numpy(), wanted))))
        mark = " (the stage's own)" if (name, steps, guidance) == recorded else ""
        rows.append(
            {"what": f"samples: {name}, {steps} steps, guidance {guidance:g}{mark}", "per_seed": per_seed,
             "accuracy": float(np.mean(per_seed))}
        )  # fmt: skip
    wall = time.perf_counter() - start
    print(
        f"Stage: {args.stage}. {len(samples)} {args.split} pairs of {args.data}, seeds {args.seeds}. "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{args.threads} thread(s); {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; {wall:.0f} s.\n"
    )
    print("| first frames | smoke colour named by the prompt | per seed |\n|---|---|---|")
    for row in rows:
        seeds = " / ".join(f"{a:.3f}" for a in row.get("per_seed", [])) or "—"
        print(f"| {row['what']} | {row['accuracy']:.3f} | {seeds} |")
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        record = {"stage": args.stage, "split": args.split, "n": len(samples), "seeds": args.seeds, "rows": rows}
        atomic_write_text(args.out, json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
