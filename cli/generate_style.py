"""`smoke-video generate --style NAME|FOLDER --style-strength S --style-scale W`: the optional first-frame style step.

A style is one the model ships (`styles/NAME/` beside its weights, listed in its model card) or a folder holding a
diffusers-format LoRA (`train_style_lora.py`'s final/) of the model's img2img base (`style_base/`). The style step
restyles the generated first frame with img2img + the LoRA (SDEdit: `--style-strength` of it re-noised, the LoRA at
weight `--style-scale`; both default to what the style records), held to the unstyled frame's smoke
(`--style-matte LOW,HIGH|off`, `pipelines/style_matte.py`; default: the style's own), and the video follows the
styled frame; the unstyled first frame is written too (`first_frame.png`, the styled one `styled_first_frame.png`).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from smoke_video.cli.errors import CLIError


MAX_STYLE_SCALE = 10.0  # as `pipelines.style_library.MAX_LORA_SCALE` (not imported: no torch at CLI start-up)
STYLED_FILE = "styled_first_frame.png"


def add_style_args(parser: argparse.ArgumentParser) -> None:
    """--style, --style-strength, --style-scale, --style-matte."""
    parser.add_argument(
        "--style",
        default=None,
        metavar="NAME|FOLDER",
        help="restyle the first frame with a style LoRA before the video: a style the model ships (e.g. inkwash, "
        "pencil; its model card lists them) or a folder holding pytorch_lora_weights.safetensors",
    )
    parser.add_argument(
        "--style-strength",
        type=float,
        default=None,
        help="with --style: how much of the first frame img2img re-noises, in (0, 1] (default: the style's own)",
    )
    parser.add_argument(
        "--style-scale",
        type=float,
        default=None,
        help=f"with --style: the LoRA's weight, in [0, {MAX_STYLE_SCALE:g}]; 0 = img2img without it (default: the "
        "style's own, 1)",
    )
    parser.add_argument(
        "--style-matte",
        default=None,
        metavar="LOW,HIGH|off",
        help="with --style: hold the styled frame to the unstyled frame's smoke, its paper elsewhere; the matte ramps "
        "from 0 to 1 between LOW and HIGH of the frame's largest smoke contrast, 0 <= LOW < HIGH <= 1; off: the "
        "step's frame as drawn (default: the style's own; the shipped styles' 0.02,0.1)",
    )


def check_style_args(args: argparse.Namespace) -> None:
    """One-line errors for the style flags, before anything loads."""
    if args.style is None:
        if args.style_strength is not None or args.style_scale is not None or args.style_matte is not None:
            raise CLIError(
                "--style-strength/--style-scale/--style-matte: expected --style NAME|FOLDER with them, got no --style"
            )
        return
    if not args.style.strip():
        raise CLIError("--style: expected a style name or a LoRA folder, got an empty string")
    strength = args.style_strength
    if strength is not None and not (math.isfinite(strength) and 0.0 < strength <= 1.0):
        raise CLIError(f"--style-strength: expected a number in (0, 1], got {strength}")
    scale = args.style_scale
    if scale is not None and not (math.isfinite(scale) and 0.0 <= scale <= MAX_STYLE_SCALE):
        raise CLIError(f"--style-scale: expected a number in [0, {MAX_STYLE_SCALE:g}], got {scale}")
    style_matte(args)


def style_matte(args: argparse.Namespace) -> dict[str, Any]:
    """`load_style`'s smoke_matte for --style-matte ({} without it: the style's own); a bad value is one CLIError."""
    spec = args.style_matte
    if spec is None:
        return {}
    if spec.strip().lower() == "off":
        return {"smoke_matte": None}
    parts = spec.split(",")
    try:
        low, high = (float(p) for p in parts)
    except ValueError:
        low = high = math.nan
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 <= low < high <= 1.0):
        raise CLIError(f"--style-matte: expected LOW,HIGH with 0 <= LOW < HIGH <= 1, or off, got {spec!r}")
    return {"smoke_matte": (low, high)}


def load_style_step(pipe: Any, args: argparse.Namespace) -> Any:
    """The call's `style` (a `LoRAStyleStep`) for --style, or None; a bad name or LoRA is one CLIError."""
    if args.style is None:
        return None
    try:
        return pipe.load_style(
            args.style, strength=args.style_strength, lora_scale=args.style_scale, **style_matte(args)
        )
    except ValueError as err:
        raise CLIError("--style: " + " ".join(str(err).split())) from None


def style_settings(step: Any) -> dict[str, Any]:
    """generate.json's record of the style step as it ran (None without one)."""
    if step is None:
        return {"style_step": None}
    return {
        "style_step": {
            "prompt": step.prompt,
            "strength": step.strength,
            "lora_scale": step.lora_scale,
            "num_inference_steps": step.num_inference_steps,
            "guidance_scale": step.guidance_scale,
            "smoke_matte": None if step.smoke_matte is None else list(step.smoke_matte),
        }
    }
