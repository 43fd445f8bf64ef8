"""`smoke-video generate`: sketch + prompt -> smoke video (mp4) and its intermediates, via `SmokeVideoPipeline`.

File I/O lives here, not in the pipeline: the sketch (and erase mask) are read by the pipeline's input rules,
and the outputs of one video are published together (`smoke_video.atomic.atomic_paths`): all of them or none,
and none that holds NaN or Inf. `--dataset DIR --split S` generates one video per scene of a built dataset,
from that scene's sketch, masked sketch and prompt, into OUT/<scene>/ (the names `eval` matches by).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from smoke_video.cli.errors import CLIError
from smoke_video.cli.generate_style import (
    STYLED_FILE,
    add_style_args,
    check_style_args,
    load_style_step,
    style_settings,
)
from smoke_video.cli.output_dir import prepare_output_dir
from smoke_video.examples import EXAMPLES, sketch_path
from smoke_video.pipelines.presets import PRESETS  # plain data: no torch at start-up
from smoke_video.pretrained import DEFAULT as SHIPPED


OUTPUT_FILES = ("video.mp4", "psi.npy", "psi.png", "masked_sketch.png", "first_frame.png", "generate.json")
MAX_SEED = 2**63 - 1  # torch.Generator.manual_seed takes 64-bit seeds
MAX_STEPS = 1000  # DDIM cannot take more steps than the 1000 training timesteps
MAX_FPS = 1000
MAX_GUIDANCE_SCALE = 100.0  # as MotionControlVideoPipeline's (not imported: no torch at CLI start-up)
MAX_MOTION_SCALE = 100.0
MAX_THREADS = 1024


@dataclass
class Job:
    """One video to generate: its inputs and the folder its files go to."""

    name: str  # the output's name (a scene name in --dataset mode)
    sketch: Any  # path or uint8 array
    prompt: str
    first_frame_sketch: Any | None  # masked sketch (dataset mode) or None
    erase_mask: str | None
    out: Path


COMMAND = "generate"
HELP = "generate a smoke video from a streamline sketch and a prompt"
DESCRIPTION = (
    "Sketch + prompt -> OUT/video.mp4, plus the intermediates: OUT/psi.npy (physical stream function, "
    "image layout; usable as `simulate --guide-psi`), OUT/psi.png (its rainbow image, the OMCM input), "
    "OUT/masked_sketch.png, OUT/first_frame.png (with --style also OUT/styled_first_frame.png, the frame "
    "the video starts from) and OUT/generate.json (the settings and where the weights came from). With "
    "--dataset: the same files in OUT/<scene>/ for every scene of --split."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sketch", default=None, help="the streamline sketch: an image, any size and polarity")
    parser.add_argument("--prompt", default=None, help="text prompt, e.g. 'thick white smoke, black background'")
    parser.add_argument(
        "--dataset",
        default=None,
        metavar="DIR",
        help="a built dataset: generate every scene of --split from its own sketch, masked sketch and prompt "
        "(instead of --sketch/--prompt), into OUT/<scene>/",
    )
    parser.add_argument("--split", default="test", help="with --dataset: train, val or test (default: test)")
    parser.add_argument("--scenes", default=None, help="with --dataset: comma-separated scene names (default: all)")
    parser.add_argument(
        "--pipeline",
        default=None,
        help="a folder written by SmokeVideoPipeline.save_pretrained, or a preset name "
        f"{sorted(PRESETS)} / a JSON or YAML config: random weights, for trying the tool out "
        f"(default: the trained pipeline shipped with the package, {SHIPPED!r})",
    )
    parser.add_argument(
        "--example",
        default=None,
        help=f"a bundled example sketch and its prompt, one of {sorted(EXAMPLES)} (--prompt overrides the prompt)",
    )
    parser.add_argument(
        "--contact-sheet",
        action="store_true",
        help="also write OUT/contact_sheet.png: sketch | psi | first frame | frames",
    )
    parser.add_argument("--erase-mask", default=None, help="image: white = part of the sketch hidden from frame 0")
    parser.add_argument("--negative-prompt", default=None, help="negative prompt for classifier-free guidance")
    parser.add_argument("--num-frames", type=int, default=16, help="frames (default: 16)")
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"denoising steps of the video and the sketch->ψ stage, <= {MAX_STEPS} (default: the model's own for the "
        "video, its U-Net's sampling_num_inference_steps, else 25; 25 for sketch->ψ; the first frame: the model's "
        "own steps if it records them)",
    )
    parser.add_argument(
        "--guidance-scale",
        type=float,
        default=None,
        help="the video stage's classifier-free guidance (default: the model's own, its video_guidance_scale; "
        "1 = none)",
    )
    parser.add_argument(
        "--first-frame-guidance-scale",
        type=float,
        default=None,
        help="the first-frame stage's classifier-free guidance (default: the model's own, its "
        "first_frame_guidance_scale; 1 = none)",
    )
    parser.add_argument(
        "--psi-guidance-scale",
        type=float,
        default=None,
        help="the sketch->psi stage's sketch guidance: > 1 follows the strokes more closely (default: the model's "
        "own, its psi_guidance_scale; 1 = none)",
    )
    parser.add_argument("--motion-scale", type=float, default=1.0, help="OMCM feature scale (default: 1.0)")
    parser.add_argument(
        "--noise-correlation",
        type=float,
        default=None,
        help="frame correlation of the video's initial noise, in [0, 1) (default: the model's own, its U-Net's "
        "sampling_noise_correlation; 0 = independent noise per frame)",
    )
    parser.add_argument(
        "--strength",
        type=float,
        default=None,
        help="how far the video stage noises its guide before denoising it (SDEdit), in [0, 1]: 0 = the guide through "
        "the autoencoder, 1 = from pure noise (default: the model's own, its U-Net's sampling_strength)",
    )
    parser.add_argument(
        "--residual-scale",
        type=float,
        default=None,
        help="for a video U-Net that samples a residual to its guide: the multiplier of that residual, in [0, 2] "
        "(1 = as sampled, 0 = the guide; default: the model's own, its U-Net's sampling_residual_scale, else 1)",
    )
    parser.add_argument(
        "--noise-warp",
        choices=["on", "off"],
        default=None,
        help="move the video's initial noise along psi's flow (default: the model's own, its U-Net's noise_warp)",
    )
    add_style_args(parser)
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("--fps", type=int, default=8, help="mp4 frame rate (default: 8)")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default: 1: the shipped models are so small that more threads buy little, and on a "
        "busy machine each extra thread waits on the others: BENCHMARKS.md, bench_generate)",
    )
    parser.add_argument("--out", default="outputs/generate", help="output directory (default: outputs/generate)")


def _check_file(flag: str, value: str | None) -> None:
    if value is None:
        return
    path = Path(value)
    if path.is_dir():
        raise CLIError(f"{flag}: expected an image file, got {value!r} (a directory)")
    if not path.is_file():
        raise CLIError(f"{flag}: expected an image file, got {value!r} (not found)")


def _apply_example(args: argparse.Namespace) -> None:
    """--example NAME: the bundled sketch (and its prompt, unless --prompt is given)."""
    if args.example is None:
        return
    if args.example not in EXAMPLES:
        raise CLIError(f"--example: expected one of {sorted(EXAMPLES)}, got {args.example!r}")
    if args.sketch is not None or args.dataset is not None:
        raise CLIError("--example: expected no --sketch or --dataset with it (it brings its own sketch), got one")
    entry = EXAMPLES[args.example]
    args.sketch = str(sketch_path(args.example))
    args.prompt = args.prompt or entry["prompt"]


def _check_args(args: argparse.Namespace) -> None:
    _apply_example(args)
    for flag, value, high in (
        ("--num-frames", args.num_frames, None),
        ("--steps", args.steps, MAX_STEPS),
        ("--fps", args.fps, MAX_FPS),
        ("--threads", args.threads, MAX_THREADS),
    ):
        if value is None:  # --steps: the model's own
            continue
        if value < 1 or (high is not None and value > high):
            wanted = f"an integer in [1, {high}]" if high else "an integer >= 1"
            raise CLIError(f"{flag}: expected {wanted}, got {value}")
    for flag, value, low, high in (
        ("--guidance-scale", args.guidance_scale, 0.0, MAX_GUIDANCE_SCALE),
        ("--motion-scale", args.motion_scale, -MAX_MOTION_SCALE, MAX_MOTION_SCALE),
    ):
        if value is not None and not (math.isfinite(value) and low <= value <= high):
            raise CLIError(f"{flag}: expected a number in [{low:g}, {high:g}], got {value}")
    for flag, value in (
        ("--first-frame-guidance-scale", args.first_frame_guidance_scale),
        ("--psi-guidance-scale", args.psi_guidance_scale),
    ):
        if value is not None and not (math.isfinite(value) and 0.0 <= value <= MAX_GUIDANCE_SCALE):
            raise CLIError(f"{flag}: expected a number in [0, {MAX_GUIDANCE_SCALE:g}], got {value}")
    if args.noise_correlation is not None and not (
        math.isfinite(args.noise_correlation) and 0.0 <= args.noise_correlation < 1.0
    ):
        raise CLIError(f"--noise-correlation: expected a number in [0, 1), got {args.noise_correlation}")
    if args.strength is not None and not (math.isfinite(args.strength) and 0.0 <= args.strength <= 1.0):
        raise CLIError(f"--strength: expected a number in [0, 1], got {args.strength}")
    if args.residual_scale is not None and not (
        math.isfinite(args.residual_scale) and 0.0 <= args.residual_scale <= 2.0
    ):
        raise CLIError(f"--residual-scale: expected a number in [0, 2], got {args.residual_scale}")
    if not 0 <= args.seed <= MAX_SEED:
        raise CLIError(f"--seed: expected an integer in [0, 2**63 - 1], got {args.seed}")
    if args.dataset is None:
        if args.sketch is None or args.prompt is None:
            given = [flag for flag, value in (("--sketch", args.sketch), ("--prompt", args.prompt)) if value]
            raise CLIError(f"--sketch/--prompt: expected both (or --dataset DIR), got {given or 'neither'}")
        _check_file("--sketch", args.sketch)
        if not args.prompt.strip():
            raise CLIError("--prompt: expected a text prompt, got an empty string")
    else:
        for flag in ("--sketch", "--prompt", "--erase-mask"):
            if getattr(args, flag[2:].replace("-", "_")) is not None:
                raise CLIError(f"{flag}: expected no {flag} with --dataset (each scene brings its own), got one")
    _check_file("--erase-mask", args.erase_mask)
    check_style_args(args)


def _dataset_jobs(args: argparse.Namespace, out: Path) -> list[Job]:
    """One job per scene of `--split` (or of `--scenes`): the sketch of its first stored frame, its masked sketch, its prompt."""
    import numpy as np

    from smoke_video.sim import scene_files as sf
    from smoke_video.sim.dataset_layout import SPLITS
    from smoke_video.sim.dataset_reader import DatasetError, is_dataset, read_manifest

    root = Path(args.dataset)
    if not is_dataset(root):
        raise CLIError(f"--dataset: expected a folder written by build-dataset, got {args.dataset!r}")
    if args.split not in SPLITS:
        raise CLIError(f"--split: expected one of {SPLITS}, got {args.split!r}")
    try:
        entries = read_manifest(root, args.split)
    except DatasetError as err:
        raise CLIError(f"--dataset: {err}") from None
    if args.scenes is not None:
        wanted = [s.strip() for s in args.scenes.split(",") if s.strip()]
        unknown = sorted(set(wanted) - {e["scene"] for e in entries})
        if unknown or not wanted:
            raise CLIError(
                f"--scenes: expected scene names of the {args.split} split, got unknown {unknown or wanted}"
            )
        entries = [e for e in entries if e["scene"] in wanted]
    if not entries:
        raise CLIError(f"--split: expected at least one complete scene in the {args.split} split, got none")
    jobs = []
    for entry in entries:
        scene_dir = root / "scenes" / entry["scene"]
        try:
            sketch = sf.PngArchive(scene_dir / "sketch.zip", rgb=False).frame(0)
            masked = sf.PngArchive(scene_dir / "masked_sketch.zip", rgb=False).frame(0)
        except ValueError as err:
            raise CLIError(f"--dataset: {err}") from None
        masked = masked if np.any(masked) else None  # no smoke on the strokes yet: the whole sketch conditions
        jobs.append(Job(entry["scene"], sketch, entry["prompt"], masked, None, out / entry["scene"]))
    return jobs


def load_pipeline(spec: str | None):
    """The pipeline, with `provenance` set: the shipped one (None), a saved folder (its record), or random weights
    from a preset / config."""
    from diffusers.utils import logging as diffusers_logging
    from transformers.utils import logging as transformers_logging

    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
    from smoke_video.pretrained import pipeline_path
    from smoke_video.provenance import Provenance

    diffusers_logging.disable_progress_bar()  # loading bars are library chatter on a one-line-errors CLI
    transformers_logging.disable_progress_bar()

    if spec is None:
        try:
            spec = str(pipeline_path(SHIPPED))
        except FileNotFoundError as err:
            raise CLIError(f"--pipeline: {err}; pass --pipeline FOLDER or a preset") from None
    path = Path(spec)
    try:
        if path.is_dir():
            if not (path / "model_index.json").is_file():
                raise CLIError(
                    f"--pipeline: expected a folder written by save_pretrained, got {spec!r} (no model_index.json)"
                )
            return SmokeVideoPipeline.from_pretrained(path)
        if spec in PRESETS or path.is_file():
            pipe = SmokeVideoPipeline.from_preset(spec)
            if pipe.provenance is None:
                pipe.provenance = Provenance("random-preset", {"preset": spec, "seed": 0})
            return pipe
    except CLIError:
        raise
    except Exception as err:  # a broken folder or config (bad bytes, unknown keys, YAML syntax): one line
        reason = " ".join(str(err).split()) or type(err).__name__
        raise CLIError(f"--pipeline: could not load {spec!r}: {reason}") from None
    raise CLIError(
        f"--pipeline: expected a saved pipeline folder, a preset {sorted(PRESETS)} or a config file, got {spec!r}"
    )


def _to_uint8(image):
    import numpy as np

    return np.round(np.clip(np.asarray(image, dtype=np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)


def _png_bytes(image) -> bytes:
    import cv2

    image = _to_uint8(image)
    ok, buf = cv2.imencode(".png", image[..., ::-1] if image.ndim == 3 else image)
    if not ok:
        raise CLIError(f"internal: could not encode an image of shape {image.shape} as PNG")
    return buf.tobytes()


def check_finite(result) -> None:
    """Raise CLIError naming each output that holds NaN or Inf (such an output is never written)."""
    import numpy as np

    bad = [
        name
        for name in ("frames", "psi", "psi_image", "first_frame", "styled_first_frame")
        if getattr(result, name) is not None
        and not np.all(np.isfinite(np.asarray(getattr(result, name), dtype=np.float32)))
    ]
    if bad:
        raise CLIError(
            f"generation produced NaN or Inf in {', '.join(bad)} (e.g. too large a --motion-scale or "
            "--guidance-scale for these weights); nothing was written"
        )


def publish(job: Job, result, settings: dict, fps: int) -> None:
    """Write the job's files together: all are published, or none (a full disk leaves no partial set)."""
    import io

    import numpy as np

    from smoke_video.atomic import atomic_paths
    from smoke_video.video_file import encode_mp4

    check_finite(result)
    psi_buf = io.BytesIO()
    np.save(psi_buf, np.asarray(result.psi[0], dtype=np.float32), allow_pickle=False)  # (H, W) physical psi
    contents = {
        "psi.npy": psi_buf.getvalue(),
        "psi.png": _png_bytes(result.psi_image[0]),
        "masked_sketch.png": _png_bytes(result.masked_sketch[0]),
        "first_frame.png": _png_bytes(result.first_frame[0]),
        "generate.json": (json.dumps(settings, indent=1, sort_keys=True) + "\n").encode(),
    }
    names = list(OUTPUT_FILES)
    if result.styled_first_frame is not None:  # the frame the video starts from
        contents[STYLED_FILE] = _png_bytes(result.styled_first_frame[0])
        names.append(STYLED_FILE)
    job.out.mkdir(parents=True, exist_ok=True)
    targets = [job.out / name for name in names]
    with atomic_paths(targets) as temporaries:
        encode_mp4(temporaries[0], _to_uint8(result.frames[0]), fps, targets[0])  # (F, H, W, 3)
        for tmp, name in zip(temporaries[1:], names[1:]):
            tmp.write_bytes(contents[name])


def write_contact_sheet(job: Job, result) -> None:
    """OUT/contact_sheet.png: the sketch | ψ image | first frame (| styled) | 6 frames of the video (one row)."""
    import numpy as np

    from smoke_video.contact_sheet import contact_sheet, write_png
    from smoke_video.pipelines.sketch_input import decode_images, sketch_tensor

    frames = np.asarray(result.frames[0])  # (F, H, W, 3) in [0, 1]
    height, width = frames.shape[1:3]
    sketch = sketch_tensor(decode_images(job.sketch, "sketch"), height, width)[0, 0].numpy()  # strokes 1
    picks = np.linspace(0, len(frames) - 1, 6).round().astype(int)
    styled = [] if result.styled_first_frame is None else [result.styled_first_frame[0]]
    row = [1.0 - sketch, result.psi_image[0], result.first_frame[0], *styled, *frames[picks]]
    labels = ["sketch", "psi image", "first frame", *["styled"] * len(styled), *[f"frame {p}" for p in picks]]
    write_png(job.out / "contact_sheet.png", contact_sheet([row], labels, cell=128))


def _read_images(args: argparse.Namespace) -> None:
    """Read --sketch and --erase-mask once before the pipeline loads: an unreadable file costs nothing."""
    from smoke_video.pipelines.sketch_input import read_image_file

    for flag, value in (("--sketch", args.sketch), ("--erase-mask", args.erase_mask)):
        if value is not None:
            try:
                read_image_file(value, flag)
            except ValueError as err:
                raise CLIError(str(err)) from None


def run(args: argparse.Namespace) -> int:
    import warnings

    import torch

    from smoke_video.models.unet_motion_control import default_noise_correlation
    from smoke_video.pipelines.pipeline_smoke_video import RandomWeightsWarning
    from smoke_video.pipelines.smoke_video_call import sketch_steps
    from smoke_video.threads import set_torch_threads

    _check_args(args)
    set_torch_threads(args.threads)
    out = prepare_output_dir(args.out)  # before any work: a bad --out costs nothing
    if args.dataset is not None:
        jobs = _dataset_jobs(args, out)
    else:
        _read_images(args)
        jobs = [Job("video", args.sketch, args.prompt, None, args.erase_mask, out)]
    warnings.filterwarnings("ignore", category=RandomWeightsWarning)  # the note below says it on stdout
    pipe = load_pipeline(args.pipeline)
    record = pipe.provenance
    if record is not None and record.is_random:
        print(f"note: --pipeline {args.pipeline!r} has random weights; the video shows the mechanics, not smoke")
    pipe.set_progress_bar_config(disable=True)
    style = load_style_step(pipe, args)
    for job in jobs:
        try:
            result = pipe(
                job.sketch,
                job.prompt,
                first_frame_sketch=job.first_frame_sketch,
                erase_mask=job.erase_mask,
                negative_prompt=args.negative_prompt,
                num_frames=args.num_frames,
                num_inference_steps=args.steps,
                guidance_scale=args.guidance_scale,
                first_frame_guidance_scale=args.first_frame_guidance_scale,
                psi_guidance_scale=args.psi_guidance_scale,
                motion_scale=args.motion_scale,
                noise_correlation=args.noise_correlation,
                strength=args.strength,
                noise_warp=None if args.noise_warp is None else args.noise_warp == "on",
                residual_scale=args.residual_scale,
                style=style,
                generator=torch.Generator().manual_seed(args.seed),
                output_type="np",
            )
        except ValueError as err:  # the pipeline's input checks: what was expected, what came in
            prefix = f"{job.name}: " if args.dataset is not None else ""
            raise CLIError(prefix + " ".join(str(err).split())) from None
        settings = {k: v for k, v in vars(args).items() if k != "func"}
        if args.example is not None:  # the bundled sketch, named inside the package, not on this machine
            settings["sketch"] = f"smoke_video/examples/{Path(args.sketch).name}"
        if settings["noise_correlation"] is None:  # record the value the model's config supplied
            settings["noise_correlation"] = default_noise_correlation(pipe.unet.config)
        # the video stage's starting point as it ran (the model's own unless told)
        settings["strength"], noise_warp, settings["guide_residual"] = pipe.video_pipeline.sampling_options(
            args.strength, None
        )
        settings["noise_warp"] = noise_warp if args.noise_warp is None else args.noise_warp == "on"
        if pipe.unet.config.residual_to_guide:
            settings["residual_scale"] = pipe.video_pipeline.residual_scale_option(args.residual_scale)
        # likewise the first frame's guidance and steps (the model's own unless told; SmokeVideoPipeline's rule)
        settings["steps"] = pipe.video_pipeline.num_inference_steps_option(args.steps)  # the video's, as it ran
        settings["sketch_steps"] = sketch_steps(args.steps, None)
        settings["first_frame_guidance_scale"], settings["first_frame_steps"] = pipe.first_frame_sampling(
            args.first_frame_guidance_scale, ldm_steps=settings["sketch_steps"]
        )
        settings["first_frame_scheduler"] = type(pipe.frame_scheduler).__name__
        if settings["psi_guidance_scale"] is None:  # the sketch guidance the model's config supplied
            settings["psi_guidance_scale"] = pipe.config.psi_guidance_scale
        if settings["guidance_scale"] is None:  # likewise the video's
            settings["guidance_scale"] = pipe.config.video_guidance_scale
        if args.dataset is not None:
            condition = "masked sketch of frame 0" if job.first_frame_sketch is not None else "the whole sketch"
            settings.update(scene=job.name, prompt=job.prompt, first_frame_condition=condition)
        settings.update(style_settings(style))
        settings["weights"] = record.to_dict() if record is not None else {"source": "unknown"}
        settings["trained_weights"] = record is not None and not record.is_random
        publish(job, result, settings, args.fps)
        if args.contact_sheet:
            write_contact_sheet(job, result)
        print(f"{job.out / 'video.mp4'}: {args.num_frames} frames; psi, first frame and settings beside it")
    return 0
