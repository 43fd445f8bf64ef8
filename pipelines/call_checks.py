"""`SmokeVideoPipeline.__call__`'s arguments, each checked under its own name, and its cost bounded before any work.

`check_call_arguments` checks every argument's type, range and finiteness the way diffusers' `check_inputs` does
("name: expected X, got Y"), before the sketch is read or letterboxed; the stages' own checks still run after.
`check_call_cost` estimates the call's memory (the sketch's letterboxing, each LDM stage's autoencoders at full
resolution; the video stage has its own `check_memory`) and its time (the U-Nets' multiply-adds over all their
steps, attention included: what makes a large size never finish on a CPU), and refuses a call that would not fit
or would run longer than `max_seconds`, naming the largest size of the same aspect ratio that would.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from smoke_video import budget


MAX_GUIDANCE_SCALE = 100.0
# Multiply-add rate assumed for one CPU core: optimistic on purpose, so that the time estimate errs low (a refusal
# means the call would run too long). The shipped models at 64^2 measured 0.4-1.4e9 per second on the 2-core VM
# (benchmarks/bench_generate.py, one torch thread); this is 4-12x that, for the larger convolutions of large sizes.
MACS_PER_SECOND = 5.0e9
MAX_CALL_SECONDS = 3600.0  # a call estimated to take longer than this is refused (SmokeVideoPipeline.max_call_seconds)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(name: str, value: Any, low: int, high: int, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if not _is_int(value) or not low <= value <= high:
        wanted = f"an integer in [{low}, {high}]" + (" or None" if allow_none else "")
        raise ValueError(f"{name}: expected {wanted}, got {value!r}")


def check_float(
    name: str, value: Any, low: float, high: float, allow_none: bool = False, high_open: bool = False
) -> None:
    if value is None and allow_none:
        return
    ok = _is_number(value) and math.isfinite(value) and low <= value and (value < high if high_open else value <= high)
    if not ok:
        wanted = f"a finite number in [{low:g}, {high:g}{')' if high_open else ']'}" + (
            " or None" if allow_none else ""
        )
        raise ValueError(f"{name}: expected {wanted}, got {value!r}")


def check_one_of(names: str, first: Any, second: Any, required: bool = True) -> None:
    """Two alternative inputs (e.g. `prompt` / `prompt_embeds`): exactly one given, or at most one if not `required`."""
    if first is not None and second is not None:
        raise ValueError(f"{names}: expected {'exactly' if required else 'at most'} one of them, got both")
    if required and first is None and second is None:
        raise ValueError(f"{names}: expected exactly one of them, got neither")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name}: expected True or False, got {value!r}")


def check_generator(generator: Any, batch_size: int) -> None:
    """None, a torch.Generator, or a list of `batch_size` of them; else a ValueError."""
    if generator is None or isinstance(generator, torch.Generator):
        return
    if isinstance(generator, (list, tuple)) and all(isinstance(g, torch.Generator) for g in generator):
        if len(generator) != batch_size:
            raise ValueError(f"generator: expected {batch_size} generators (one per sample), got {len(generator)}")
        return
    raise ValueError(
        f"generator: expected a torch.Generator (or a list of them) or None, got {type(generator).__name__}"
    )


def _train_steps(scheduler: Any) -> int:
    return int(scheduler.config.get("num_train_timesteps", 1000))


def check_call_arguments(pipe: Any, args: dict[str, Any]) -> None:
    """Every argument of `SmokeVideoPipeline.__call__` (as a dict), under its own name; see the module doc."""
    video_steps, psi_steps = _train_steps(pipe.scheduler), _train_steps(pipe.psi_scheduler)
    frame_steps = _train_steps(pipe.frame_scheduler)
    check_int("num_inference_steps", args["num_inference_steps"], 1, video_steps, True)
    check_int("sketch_num_inference_steps", args["sketch_num_inference_steps"], 1, min(psi_steps, frame_steps), True)
    check_int("first_frame_num_inference_steps", args["first_frame_num_inference_steps"], 1, frame_steps, True)
    check_int("num_frames", args["num_frames"], 1, pipe.unet.config.motion_max_seq_length)
    for name in ("height", "width"):
        check_int(name, args[name], 1, 1 << 20, allow_none=True)
    check_float("guidance_scale", args["guidance_scale"], 0.0, MAX_GUIDANCE_SCALE, allow_none=True)
    check_float("strength", args["strength"], 0.0, 1.0, allow_none=True)
    if args["noise_warp"] is not None:
        check_bool("noise_warp", args["noise_warp"])
    pipe.video_pipeline.residual_scale_option(args["residual_scale"])  # its range, and a residual U-Net for it
    for name in ("first_frame_guidance_scale", "psi_guidance_scale"):
        check_float(name, args[name], 0.0, MAX_GUIDANCE_SCALE, allow_none=True)
    check_float("motion_scale", args["motion_scale"], -100.0, 100.0)
    check_int("motion_control_timestep_threshold", args["motion_control_timestep_threshold"], 0, video_steps, True)
    check_float("guide_scale", args["guide_scale"], -100.0, 100.0, allow_none=True)
    check_float("noise_correlation", args["noise_correlation"], 0.0, 1.0, allow_none=True, high_open=True)
    for name in ("first_frame_replacement", "return_dict"):
        check_bool(name, args[name])
    for name in ("prompt", "negative_prompt"):
        value = args[name]
        if value is None and name == "negative_prompt":
            continue
        if isinstance(value, str):
            continue
        if not (isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value)):
            raise ValueError(f"{name}: expected a string or a non-empty list of strings, got {value!r:.80}")
    latents = args["latents"]
    if latents is not None:
        if not isinstance(latents, torch.Tensor):
            raise ValueError(f"latents: expected a torch.Tensor or None, got {type(latents).__name__}")
        if not latents.is_floating_point() or not bool(torch.isfinite(latents).all()):
            raise ValueError("latents: expected finite floating-point values, got NaN, Inf or integers")
    callback = args["callback_on_step_end"]
    if callback is not None and not callable(callback):
        raise ValueError(f"callback_on_step_end: expected a callable or None, got {type(callback).__name__}")
    inputs = args["callback_on_step_end_tensor_inputs"]
    if not (isinstance(inputs, (list, tuple)) and all(isinstance(k, str) for k in inputs)):
        raise ValueError(f"callback_on_step_end_tensor_inputs: expected a list of names, got {inputs!r:.80}")


# ---- cost -------------------------------------------------------------------------------------------------------


def unet_macs(config: Any, latent_h: int, latent_w: int) -> float:
    """Multiply-adds of one forward of a `UNet2DModel` / `UNet2DConditionModel`-like config at a latent size:
    3x3 convolutions of its ResNets (down, and up with one more layer) and self-attention (QK^T and AV) where a
    block has attention."""
    channels = list(config.block_out_channels)
    layers = config.layers_per_block if isinstance(config.layers_per_block, int) else max(config.layers_per_block)
    kinds = list(config.down_block_types)
    total = 0.0
    for level, width in enumerate(channels):
        pixels = (latent_h / 2**level) * (latent_w / 2**level)
        resnets = layers + (layers + 1)  # down and up path
        total += resnets * 2 * 9 * width * width * pixels
        if "Attn" in kinds[level] or "CrossAttn" in kinds[level]:
            total += resnets * (2 * pixels * pixels * width + 4 * pixels * width * width)
    return total


def _vae_factor(vae: Any) -> int:
    return 2 ** (len(vae.config.block_out_channels) - 1)


def call_cost(
    pipe: Any, batch: int, height: int, width: int, steps: dict[str, int], copies: dict[str, int]
) -> tuple[float, str, float]:
    """(bytes, what dominates, seconds) of the sketch stages and the video U-Net at this size."""
    pixels = float(height * width)
    memory = {
        "the sketch letterboxed": 4.0 * batch * pixels * 4,
        "the sketch->psi autoencoders at full resolution": budget.full_resolution_bytes(
            batch, max(pipe.psi_cond_vae.config.block_out_channels[0], pipe.psi_vae.config.block_out_channels[0]),
            height, width,
        ),
        "the first-frame autoencoders at full resolution": budget.full_resolution_bytes(
            batch, max(pipe.frame_cond_vae.config.block_out_channels[0], pipe.frame_vae.config.block_out_channels[0]),
            height, width,
        ),
    }  # fmt: skip
    seconds = 0.0
    for stage, unet, vae in (
        ("stream", pipe.psi_unet, pipe.psi_vae),
        ("first_frame", pipe.frame_unet, pipe.frame_vae),
    ):
        f = _vae_factor(vae)
        macs = unet_macs(unet.config, height / f, width / f) * steps[stage] * copies[stage] * batch
        seconds += macs / MACS_PER_SECOND
    f = _vae_factor(pipe.vae)
    try:  # the video U-Net's image layers, once per frame (its motion layers attend over frames: small)
        video = unet_macs(pipe.unet.config, height / f, width / f)
        seconds += video * steps["video"] * copies["video"] * batch * steps["frames"] / MACS_PER_SECOND
    except (AttributeError, TypeError, KeyError):
        pass  # a video U-Net config of another shape: its own check_memory bounds it
    what, needed = max(memory.items(), key=lambda item: item[1])
    return sum(memory.values()), what, seconds


def check_call_cost(
    pipe: Any,
    batch: int,
    height: int,
    width: int,
    steps: dict[str, int],
    copies: dict[str, int],
    multiple: int,
    max_seconds: float = MAX_CALL_SECONDS,
    available: int | None = None,
) -> None:
    """Refuse (ValueError naming height/width) a call whose memory or time estimate is out of reach, with the
    largest size of the same aspect ratio (multiples of `multiple`) that fits."""
    available = budget.available_memory() if available is None else available
    needed, what, seconds = call_cost(pipe, batch, height, width, steps, copies)
    if needed <= available and seconds <= max_seconds:
        return
    fits = _largest_fitting(pipe, batch, height, width, steps, copies, multiple, max_seconds, available)
    suggestion = f"; at most about {fits[0]}x{fits[1]} fits" if fits else ""
    if needed > available:
        raise ValueError(
            f"height/width: expected a size that fits in memory, got {height}x{width} needing about "
            f"{budget.format_bytes(needed)} ({what}) with {budget.format_bytes(available)} available{suggestion}"
        )
    raise ValueError(
        f"height/width: expected a call that finishes within {budget.format_seconds(max_seconds)}, got {height}x{width}"
        f": about {budget.format_seconds(seconds)} of the U-Nets' steps on one CPU core{suggestion}"
    )


def _largest_fitting(pipe, batch, height, width, steps, copies, multiple, max_seconds, available):
    low, high = 0.0, 1.0
    for _ in range(30):
        mid = (low + high) / 2
        h = max(multiple, int(height * mid) // multiple * multiple)
        w = max(multiple, int(width * mid) // multiple * multiple)
        needed, _, seconds = call_cost(pipe, batch, h, w, steps, copies)
        low, high = (mid, high) if needed <= available and seconds <= max_seconds else (low, mid)
    h = int(height * low) // multiple * multiple
    w = int(width * low) // multiple * multiple
    return (h, w) if h >= multiple and w >= multiple else None
