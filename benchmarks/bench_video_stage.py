"""The video stage against the truth, beside the non-learned baselines it is given (`eval.video_truth_quality`).

Run: python benchmarks/bench_video_stage.py --pipeline FOLDER --data DATASET_DIR
         [--split test] [--n-scenes 20] [--seeds 0 1] [--steps N] [--threads 1] [--out FILE.json]
         [--strengths 0.04 0.2 0.5 1] [--samplings 1:1] [--contact-sheet FILE.png]

FOLDER is a `SmokeVideoPipeline` folder (its video stage is measured) or a `MotionControlVideoPipeline` folder
(a trained video stage alone, e.g. `train_video.py`'s final/). Prints a markdown table (rows: learned ways of
making the video and the baselines; columns: PSNR and SSIM of frames 1..F-1 vs the truth, flow direction vs the
truth's own flow, speed ratio, last-frame smoke colour error, frame 0 vs the first frame) with each seed's row,
then the issue's targets, for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from smoke_video.atomic import atomic_write_text
from smoke_video.contact_sheet import contact_sheet, write_png
from smoke_video.eval.video_truth_quality import (
    VideoTruthConfig,
    first_windows,
    learned_video,
    markdown_table,
    summarise,
    video_truth_quality,
)
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.threads import set_torch_threads


def load_video_stage(folder: str) -> MotionControlVideoPipeline:
    """The video stage of a combined folder, or a video-stage folder itself."""
    index = Path(folder) / "model_index.json"
    if not index.is_file():
        raise SystemExit(f"--pipeline: expected a pipeline folder with model_index.json, got {folder!r}")
    class_name = json.loads(index.read_text())["_class_name"]
    name = class_name[-1] if isinstance(class_name, list) else class_name
    if name == "MotionControlVideoPipeline":
        return MotionControlVideoPipeline.from_pretrained(folder)
    return SmokeVideoPipeline.from_pretrained(folder).video_pipeline


def truth_sheet(pipe: MotionControlVideoPipeline, windows: list[dict], config: VideoTruthConfig) -> np.ndarray:
    """Rows: one per window; columns: the truth's frames 0, 5, 10, 15, then the shipped video's (seed 0)."""
    picks = [f for f in (0, 5, 10, 15) if f < config.num_frames]
    rows = []
    for window in windows:
        truth = unit_rgb(window["video"]).permute(0, 2, 3, 1).numpy()
        ours = learned_video("shipped", pipe, window, config.seeds[0], config)
        rows.append([truth[f] for f in picks] + [ours[f] for f in picks])
    labels = [f"truth {f}" for f in picks] + [f"ours {f}" for f in picks]
    return contact_sheet(rows, labels, cell=96)


def parse_sampling(text: str) -> tuple[float, int, float | None]:
    """ "S:N[:R]" -> (strength S in [0, 1], N >= 1 denoising steps, residual scale R in [0, 2] or None)."""
    try:
        strength, steps, *scale = text.split(":")
        if len(scale) > 1:
            raise ValueError(text)
        result = float(strength), int(steps), float(scale[0]) if scale else None
    except ValueError:
        raise SystemExit(
            f"--samplings: expected STRENGTH:STEPS[:RESIDUAL_SCALE] such as 1:1:0.5, got {text!r}"
        ) from None
    if not (0.0 <= result[0] <= 1.0 and result[1] >= 1 and (result[2] is None or 0.0 <= result[2] <= 2.0)):
        raise SystemExit(
            f"--samplings: expected a strength in [0, 1], steps >= 1 and a residual scale in [0, 2], got {text!r}"
        )
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--n-scenes", type=int, default=20)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=None, help="[the video U-Net's recorded count, else 25]")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--strengths", type=float, nargs="*", default=[], help="extra rows: the shipped defaults at these strengths"
    )
    parser.add_argument(
        "--samplings",
        nargs="*",
        default=[],
        metavar="S:N[:R]",
        help="extra rows: the shipped defaults at strength S with N denoising steps (e.g. 1:1, an x0 model's mean), "
        "and the sampled residual scaled by R (a residual U-Net's residual_scale)",
    )
    parser.add_argument("--out", default=None, help="write the per-window values and the summary as JSON")
    parser.add_argument(
        "--contact-sheet",
        default=None,
        help="write a PNG: for six windows, the truth's frames 0/5/10/15 then the shipped video's (seed 0)",
    )
    args = parser.parse_args(argv)
    set_torch_threads(args.threads)
    config = VideoTruthConfig(
        split=args.split,
        n_scenes=args.n_scenes,
        seeds=tuple(args.seeds),
        num_inference_steps=args.steps,
        strengths=tuple(args.strengths),
        samplings=tuple(parse_sampling(text) for text in args.samplings),
    )
    pipe = load_video_stage(args.pipeline)
    set_torch_threads(args.threads)  # loading may reset it (accelerate, transformers)
    start = time.perf_counter()
    windows = first_windows(args.data, config)
    results = video_truth_quality(pipe, windows, config, log=lambda m: print(m, file=sys.stderr, flush=True))
    summary = summarise(results)
    unet = pipe.unet.config
    print(
        f"# video stage vs the truth: {args.pipeline}, {len(windows)} {args.split} windows x seeds {args.seeds}, "
        f"{pipe.num_inference_steps_option(args.steps)} steps, residual scale {pipe.residual_scale_option(None):g}, "
        f"guide {unet.first_frame_guide}, strength {getattr(unet, 'sampling_strength', None)}, "
        f"noise warp {getattr(unet, 'noise_warp', False)}, guide residual {getattr(unet, 'guide_residual', False)}; "
        f"{platform.node()} {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} thread(s), {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
        f"{time.perf_counter() - start:.0f} s\n"
    )
    print(markdown_table(summary))
    if args.out:
        atomic_write_text(args.out, json.dumps({"summary": summary, "per_window": results}, indent=1))
    if args.contact_sheet:
        write_png(args.contact_sheet, truth_sheet(pipe, windows[:6], config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
