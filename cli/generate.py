"""`smoke-video generate`: sketch + prompt -> smoke video (mp4) and its intermediates, via `SmokeVideoPipeline`.

File I/O lives here, not in the pipeline: the sketch (and erase mask) are read by the pipeline's input rules,
and every output is written atomically.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from smoke_video.cli.errors import CLIError
from smoke_video.cli.output_dir import prepare_output_dir
from smoke_video.pipelines.presets import PRESETS  # plain data: no torch at start-up


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "generate",
        help="generate a smoke video from a streamline sketch and a prompt",
        description=(
            "Sketch + prompt -> OUT/video.mp4, plus the intermediates: OUT/psi.npy (physical stream function, "
            "image layout; usable as `simulate --guide-psi`), OUT/psi.png (its rainbow image, the OMCM input), "
            "OUT/masked_sketch.png, OUT/first_frame.png and OUT/generate.json (the settings)."
        ),
    )
    parser.add_argument("--sketch", required=True, help="the streamline sketch: an image, any size and polarity")
    parser.add_argument("--prompt", required=True, help="text prompt, e.g. 'thick white smoke, black background'")
    parser.add_argument(
        "--pipeline",
        default="tiny",
        help="a folder written by SmokeVideoPipeline.save_pretrained (trained weights), or a preset name "
        f"{sorted(PRESETS)} / a JSON or YAML config: random weights, for trying the tool out (default: tiny)",
    )
    parser.add_argument("--erase-mask", default=None, help="image: white = part of the sketch hidden from frame 0")
    parser.add_argument("--negative-prompt", default=None, help="negative prompt for classifier-free guidance")
    parser.add_argument("--num-frames", type=int, default=16, help="frames (default: 16)")
    parser.add_argument("--steps", type=int, default=25, help="denoising steps of each stage (default: 25)")
    parser.add_argument("--guidance-scale", type=float, default=7.5, help="classifier-free guidance (default: 7.5)")
    parser.add_argument("--motion-scale", type=float, default=1.0, help="OMCM feature scale (default: 1.0)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--fps", type=int, default=8, help="mp4 frame rate (default: 8)")
    parser.add_argument("--out", default="outputs/generate", help="output directory (default: outputs/generate)")
    parser.set_defaults(func=run)
    return parser


def _check_args(args: argparse.Namespace) -> None:
    for flag, value in (("--num-frames", args.num_frames), ("--steps", args.steps), ("--fps", args.fps)):
        if value < 1:
            raise CLIError(f"{flag}: expected an integer >= 1, got {value}")
    for flag, value in (("--guidance-scale", args.guidance_scale), ("--motion-scale", args.motion_scale)):
        if not math.isfinite(value):
            raise CLIError(f"{flag}: expected a finite number, got {value}")
    if args.seed < 0:
        raise CLIError(f"--seed: expected an integer >= 0, got {args.seed}")
    for flag, value in (("--sketch", args.sketch), ("--erase-mask", args.erase_mask)):
        if value is not None and not Path(value).is_file():
            raise CLIError(f"{flag}: expected an image file, got {value!r} (not found)")
    if not args.prompt.strip():
        raise CLIError("--prompt: expected a text prompt, got an empty string")


def _load_pipeline(spec: str):
    """(pipeline, trained?) from a saved folder, or random weights from a preset / config file."""
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    path = Path(spec)
    try:
        if path.is_dir():
            if not (path / "model_index.json").is_file():
                raise CLIError(
                    f"--pipeline: expected a folder written by save_pretrained, got {spec!r} (no model_index.json)"
                )
            return SmokeVideoPipeline.from_pretrained(path), True
        if spec in PRESETS or path.is_file():
            return SmokeVideoPipeline.from_preset(spec), False
    except (OSError, ValueError, KeyError) as err:
        raise CLIError(f"--pipeline: could not load {spec!r}: {err}") from None
    raise CLIError(
        f"--pipeline: expected a saved pipeline folder, a preset {sorted(PRESETS)} or a config file, got {spec!r}"
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from smoke_video.atomic import atomic_path, atomic_write_text
    from smoke_video.video_file import write_mp4

    _check_args(args)
    out = prepare_output_dir(args.out)
    # diffusers' UNetMotionModel.from_unet2d warns about an empty list of fp32 modules on every build; a CLI
    # user gets our one-line messages, not library chatter (errors still surface as exceptions).
    from diffusers.utils import logging as diffusers_logging

    diffusers_logging.set_verbosity_error()
    pipe, trained = _load_pipeline(args.pipeline)
    if not trained:
        print(f"note: --pipeline {args.pipeline!r} has random weights; the video shows the mechanics, not smoke")
    try:
        result = pipe(
            args.sketch,
            args.prompt,
            erase_mask=args.erase_mask,
            negative_prompt=args.negative_prompt,
            num_frames=args.num_frames,
            num_inference_steps=args.steps,
            guidance_scale=args.guidance_scale,
            motion_scale=args.motion_scale,
            generator=torch.Generator().manual_seed(args.seed),
            output_type="np",
        )
    except ValueError as err:  # the pipeline's input checks: what was expected, what came in
        raise CLIError(str(err)) from None

    def to_uint8(image: np.ndarray) -> np.ndarray:
        return np.round(np.clip(np.asarray(image, dtype=np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)

    def write_png(name: str, image: np.ndarray) -> None:
        import cv2

        image = to_uint8(image)
        with atomic_path(out / name) as tmp:
            if not cv2.imwrite(str(tmp), image[..., ::-1] if image.ndim == 3 else image):
                raise CLIError(f"--out: could not write {out / name}")

    write_mp4(out / "video.mp4", to_uint8(result.frames[0]), args.fps)  # (F, H, W, 3)
    with atomic_path(out / "psi.npy") as tmp:
        np.save(tmp, np.asarray(result.psi[0], dtype=np.float32))  # (H, W) physical psi, image layout
    write_png("psi.png", result.psi_image[0])
    write_png("masked_sketch.png", result.masked_sketch[0])
    write_png("first_frame.png", result.first_frame[0])
    settings = {k: v for k, v in vars(args).items() if k != "func"}
    atomic_write_text(out / "generate.json", json.dumps({**settings, "trained_weights": trained}, indent=1) + "\n")
    print(f"{out / 'video.mp4'}: {args.num_frames} frames; psi, first frame and settings beside it")
    return 0
