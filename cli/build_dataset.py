"""`smoke-video build-dataset`: simulate and store a dataset preset (every config field overridable)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from smoke_video import budget
from smoke_video.cli import config_flags
from smoke_video.cli.errors import CLIError
from smoke_video.sim.dataset_config import PRESETS, ConfigError, DatasetConfig, preset_config


EXCLUDE = ("preset",)  # chosen by --preset


COMMAND = "build-dataset"
HELP = "simulate a dataset preset: frames, psi, sketches, masked sketches, prompts, manifest"
DESCRIPTION = (
    "Build (or resume) a dataset. Every DatasetConfig field can be overridden; the resolved config is "
    "saved as OUT/config.json, and rerunning the same command finishes missing scenes."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`build-dataset`'s options and one option per DatasetConfig field."""
    parser.add_argument("--preset", default="tiny", help=f"starting config, one of {sorted(PRESETS)} (default: tiny)")
    parser.add_argument("--out", default=None, help="output directory (default: data/PRESET)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    parser.add_argument("--shard", default="0/1", help="build only scenes with index %% N == I, given as I/N")
    config_flags.add_size_flag(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--verify", action="store_true", help="check the sha256 of finished scenes; rebuild bad ones")
    group = parser.add_argument_group("config overrides (defaults come from the preset; tiny's shown)")
    config_flags.add_config_flags(group, DatasetConfig, PRESETS["tiny"], exclude=EXCLUDE, label="tiny")


def parse_shard(text: str) -> tuple[int, int]:
    """'I/N' -> (I, N) with 0 <= I < N."""
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not match or not int(match[1]) < int(match[2]):
        raise CLIError(f"--shard: expected I/N with 0 <= I < N (e.g. 0/4), got {text!r}")
    return int(match[1]), int(match[2])


def resolve_config(args: argparse.Namespace) -> DatasetConfig:
    """The preset with the command line's overrides, as a validated DatasetConfig."""
    if args.preset not in PRESETS:
        raise CLIError(f"--preset: expected one of {sorted(PRESETS)}, got {args.preset!r}")
    given = config_flags.config_overrides(args, DatasetConfig, exclude=EXCLUDE)
    try:
        return preset_config(args.preset, **config_flags.with_size(given, args.size))
    except ConfigError as err:
        raise config_flags.config_error(err, args.size, given) from None


MAX_WORKERS = 1024
WARMUP_STEPS = 40  # SimParams.warmup_steps: simulated before any stored frame
# bytes per pixel and stored frame a worker holds for one scene: psi (float32 at most) + three PNGs (at most raw)
BYTES_PER_PIXEL_FRAME = 4 + 3 + 1 + 1


def check_budget(cfg: DatasetConfig, workers: int) -> None:
    """Refuse, with the estimate, scenes that cannot fit in memory (one per worker) or cannot finish."""
    try:
        per_scene = cfg.clip_length * cfg.height * cfg.width * BYTES_PER_PIXEL_FRAME
        what = f"{workers} worker(s) x one {cfg.height}x{cfg.width} scene of {cfg.clip_length:,} stored frames"
        budget.check_memory("--size/--clip-end", per_scene * workers, what)
        steps = WARMUP_STEPS + cfg.clip_end * cfg.steps_per_frame
        budget.check_simulation("--n-frames/--clip-end/--steps-per-frame", cfg.height, cfg.width, steps, "one scene")
    except budget.BudgetError as err:
        raise CLIError(str(err)) from None


def run(args: argparse.Namespace) -> int:
    """Build (or resume) the dataset the arguments describe; 0 on success."""
    from smoke_video.sim.dataset_build import OutputError, build_dataset

    cfg = resolve_config(args)
    shard = parse_shard(args.shard)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise CLIError(f"--workers: expected an integer in [1, {MAX_WORKERS}], got {args.workers}")
    if args.out == "":
        raise CLIError("--out: expected a directory path, got ''")
    check_budget(cfg, args.workers)
    out = Path(args.out) if args.out is not None else Path("data") / cfg.preset
    try:
        result = build_dataset(
            cfg, out, workers=args.workers, shard=shard, progress=not args.quiet, verify=args.verify
        )
    except OutputError as err:
        raise CLIError(f"--out: {err}") from None
    except RuntimeError as err:  # a scene failed (e.g. the simulator detected NaN); the message names it
        raise CLIError(f"simulation failed: {err}") from None
    except MemoryError:
        raise CLIError(
            f"--size: a {cfg.height}x{cfg.width} scene of {cfg.clip_end} frames does not fit in memory"
        ) from None
    print(
        f"{out}: built {result.built} scene(s), {result.skipped} already done; "
        f"{result.complete}/{result.total} complete; manifest {out / 'manifest.jsonl'}"
    )
    return 0
