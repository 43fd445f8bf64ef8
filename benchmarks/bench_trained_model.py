"""Does a pipeline meet its quality targets? Every figure beside its floor, baseline and ceiling, on a test split.

Run: python benchmarks/bench_trained_model.py --pipeline FOLDER|PRESET|CONFIG --data DATASET_DIR
         [--split test] [--n-sketches 20] [--seeds 0 1] [--steps N] [--num-frames 16] [--threads 1] [--out DIR]

Prints a markdown table (metric | model | floor | baseline | ceiling | target | met?) and its rows as JSON, for
BENCHMARKS.md; `--out DIR` also gets `quality.md` and `quality.json` (rows, per-sample values, settings). The
measurements are `smoke_video.eval.pipeline_quality` and `motion_control_quality` (see their docstrings). A
preset (`tiny`) builds random weights: the run then checks the mechanics, not a model.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from smoke_video.eval.pipeline_quality import QualityConfig
from smoke_video.eval.quality_run import SECTIONS, evaluate_pipeline
from smoke_video.eval.quality_table import markdown_table, rows_json
from smoke_video.models.unet_motion_control import default_noise_correlation
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.presets import PRESETS
from smoke_video.pipelines.smoke_video_call import sketch_steps
from smoke_video.threads import set_torch_threads


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pipeline", required=True, help="SmokeVideoPipeline folder, preset name or config file")
    p.add_argument("--data", required=True, type=Path, help="dataset directory (smoke-video build-dataset)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--n-sketches", type=int, default=20, help="samples per measurement (default 20)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="denoising steps of every stage (default: the model's own, as generate: the video U-Net's, 25 for ψ)",
    )
    p.add_argument("--num-frames", type=int, default=16)
    p.add_argument(
        "--guidance-scale",
        type=float,
        default=None,
        help="video stage (default: the model's own video_guidance_scale)",
    )
    p.add_argument(
        "--noise-correlation",
        type=float,
        default=None,
        help="frame correlation of the video's initial noise (default: the model's own, as generate)",
    )
    p.add_argument(
        "--first-frame-guidance-scale",
        type=float,
        default=None,
        help="the first-frame stage's classifier-free guidance (default: the model's own first_frame_guidance_scale)",
    )
    p.add_argument(
        "--psi-guidance-scale",
        type=float,
        default=None,
        help="the sketch->psi stage's sketch guidance (default: the model's own psi_guidance_scale)",
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        default=list(SECTIONS),
        metavar="SECTION",
        help=f"measure only these sections (default all: {', '.join(repr(x) for x in SECTIONS)})",
    )
    p.add_argument("--sample-stride", type=int, default=None, help="video windows' stride (default: the dataset's)")
    p.add_argument("--floor-seed", type=int, default=1234, help="weight seed of the random-weight floor")
    p.add_argument("--cost-runs", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--out", type=Path, default=None, help="write quality.md and quality.json here")
    args = p.parse_args(argv)
    for name in ("n_sketches", "steps", "num_frames", "cost_runs", "threads"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: expected an integer >= 1, got {getattr(args, name)}")
    if args.n_sketches < 2:
        p.error(f"--n-sketches: expected at least 2 (each sample is compared with another), got {args.n_sketches}")
    if not (args.data / "manifest.jsonl").is_file():
        p.error(f"--data: expected a built dataset directory with manifest.jsonl, got {str(args.data)!r}")
    return args


def load_pipeline(name: str) -> tuple[SmokeVideoPipeline, str]:
    """A saved folder (trained weights) or a preset / config file (random weights); and which it was."""
    if os.path.isdir(name):
        return SmokeVideoPipeline.from_pretrained(name), f"folder {name}"
    if name in PRESETS or os.path.isfile(name):
        return SmokeVideoPipeline.from_config(
            name
        ), f"config {name} (random weights unless it names pretrained stages)"
    raise SystemExit(
        f"--pipeline: expected a pipeline folder, a preset {sorted(PRESETS)} or a config file, got {name!r}"
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    set_torch_threads(args.threads)
    config = QualityConfig(
        split=args.split,
        n_sketches=args.n_sketches,
        seeds=tuple(args.seeds),
        num_frames=args.num_frames,
        num_inference_steps=args.steps,
        guidance_scale=args.guidance_scale,
        noise_correlation=args.noise_correlation,
        first_frame_guidance_scale=args.first_frame_guidance_scale,
        psi_guidance_scale=args.psi_guidance_scale,
        sample_stride=args.sample_stride,
        floor_seed=args.floor_seed,
        cost_runs=args.cost_runs,
    )
    start = time.perf_counter()
    load_before = os.getloadavg()[0]
    pipe, source = load_pipeline(args.pipeline)
    correlation = (
        default_noise_correlation(pipe.unet.config) if args.noise_correlation is None else args.noise_correlation
    )
    origin = "the model's own" if args.noise_correlation is None else "given"
    ff_guidance = args.first_frame_guidance_scale
    ff_origin = "the model's own" if ff_guidance is None else "given"
    ff_guidance, ff_steps = pipe.first_frame_sampling(
        ff_guidance, ldm_steps=sketch_steps(config.num_inference_steps, None)
    )
    psi_guidance = pipe.config.psi_guidance_scale if args.psi_guidance_scale is None else args.psi_guidance_scale
    psi_origin = "the model's own" if args.psi_guidance_scale is None else "given"
    guidance = pipe.config.video_guidance_scale if args.guidance_scale is None else args.guidance_scale
    guidance_origin = "the model's own" if args.guidance_scale is None else "given"
    report = evaluate_pipeline(
        pipe, args.data, config, log=lambda m: print(m, file=sys.stderr, flush=True), sections=tuple(args.only)
    )
    wall = time.perf_counter() - start
    load_after = os.getloadavg()[0]
    pairing = "; ".join(
        f"{kind}: {p['samples']} samples from {p['scenes']} scene(s), {p['same_scene_partners']} partner(s) from the same scene"
        for kind, p in report["pairing"].items()
    )
    header = (
        f"Pipeline: {source}. Data: {args.data} ({args.split} split); {pairing}. Seeds {list(config.seeds)}, "
        f"{pipe.video_pipeline.num_inference_steps_option(config.num_inference_steps)} video steps "
        f"({sketch_steps(config.num_inference_steps, None)} for ψ), {config.num_frames} frames, guidance {guidance:g} ({guidance_origin}), "
        f"noise correlation {correlation:g} ({origin}), first-frame guidance {ff_guidance:g} ({ff_origin}), "
        f"first frame sampled by {type(pipe.frame_scheduler).__name__} in {ff_steps} steps, "
        f"sketch guidance of ψ {psi_guidance:g} ({psi_origin}). "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} with "
        f"{args.threads} thread(s), load average {load_before:.1f} → {load_after:.1f}; "
        f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC; whole run {wall:.0f} s "
        f"({', '.join(f'{k} {v:.0f} s' for k, v in report['seconds'].items())})."
    )
    table = markdown_table(report["rows"])
    rows = rows_json(report["rows"])
    print(header + "\n\n" + table + "\n\n```json\n" + json.dumps(rows, ensure_ascii=False) + "\n```")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "quality.md").write_text(header + "\n\n" + table + "\n", encoding="utf-8")
        full = {
            "pipeline": source,
            "data": str(args.data),
            "header": header,
            "rows": rows,
            "pairing": report["pairing"],
            "seconds": report["seconds"],
            "wall_seconds": wall,
            "config": report["config"],
            "threads": args.threads,
            "raw": report["raw"],
        }
        (args.out / "quality.json").write_text(json.dumps(full, ensure_ascii=False, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
