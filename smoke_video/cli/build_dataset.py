"""`smoke-video build-dataset`: simulate and store a dataset preset (every config field overridable)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
from pathlib import Path
from typing import TYPE_CHECKING

from smoke_video.cli.errors import CLIError


if TYPE_CHECKING:
    from smoke_video.sim.dataset_config import DatasetConfig


def _config_fields() -> list[dataclasses.Field]:
    from smoke_video.sim.dataset_config import DatasetConfig

    return [f for f in dataclasses.fields(DatasetConfig) if f.name != "preset"]


def _field_comments() -> dict[str, str]:
    """Each DatasetConfig field's trailing comment (the documentation lives beside the field)."""
    import inspect

    from smoke_video.sim.dataset_config import DatasetConfig

    try:
        source = inspect.getsource(DatasetConfig)
    except (OSError, TypeError):
        return {}
    return dict(re.findall(r"^\s+(\w+): [^=]+= .+?  # (.+)$", source, flags=re.M))


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `build-dataset`, its options and one option per DatasetConfig field."""
    from smoke_video.sim.dataset_config import PRESETS

    parser = subparsers.add_parser(
        "build-dataset",
        help="simulate a dataset preset: frames, psi, sketches, masked sketches, prompts, manifest",
        description=(
            "Build (or resume) a dataset. Every DatasetConfig field can be overridden; the resolved config is "
            "saved as OUT/config.json, and rerunning the same command finishes missing scenes."
        ),
    )
    parser.add_argument("--preset", default="tiny", help=f"starting config, one of {sorted(PRESETS)} (default: tiny)")
    parser.add_argument("--out", default=None, help="output directory (default: data/PRESET)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default: 1)")
    parser.add_argument("--shard", default="0/1", help="build only scenes with index %% N == I, given as I/N")
    parser.add_argument("--size", type=int, default=None, help="sets both --height and --width")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--verify", action="store_true", help="check the sha256 of finished scenes; rebuild bad ones")
    group = parser.add_argument_group("config overrides (defaults come from the preset; tiny's shown)")
    comments = _field_comments()
    for f in _config_fields():
        kind = {"int": int, "float": float, "str": str}[str(f.type)]
        text = f"{comments.get(f.name, f.name)} (tiny: {f.default})".replace("%", "%%")
        group.add_argument(
            _flag(f.name), type=kind, default=None, metavar=str(f.type).upper(), dest=f"cfg_{f.name}", help=text
        )
    parser.set_defaults(func=run)
    return parser


def parse_shard(text: str) -> tuple[int, int]:
    """'I/N' -> (I, N) with 0 <= I < N."""
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not match or not int(match[1]) < int(match[2]):
        raise CLIError(f"--shard: expected I/N with 0 <= I < N (e.g. 0/4), got {text!r}")
    return int(match[1]), int(match[2])


def resolve_config(args: argparse.Namespace) -> DatasetConfig:
    """The preset with the command line's overrides, as a validated DatasetConfig."""
    from smoke_video.sim.dataset_config import PRESETS, ConfigError, preset_config

    if args.preset not in PRESETS:
        raise CLIError(f"--preset: expected one of {sorted(PRESETS)}, got {args.preset!r}")
    overrides = {f.name: getattr(args, f"cfg_{f.name}") for f in _config_fields()}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if args.size is not None:
        overrides.setdefault("height", args.size)
        overrides.setdefault("width", args.size)
    if "dt" in overrides and not (math.isfinite(overrides["dt"]) and overrides["dt"] > 0):
        raise CLIError(f"--dt: expected a finite time step > 0, got {overrides['dt']}")
    try:
        return preset_config(args.preset, **overrides)
    except ConfigError as err:
        flag = "--size" if err.field in ("height", "width") and args.size is not None else _flag(err.field)
        raise CLIError(f"{flag}: {err.message}") from None


def run(args: argparse.Namespace) -> int:
    """Build (or resume) the dataset the arguments describe; 0 on success."""
    from smoke_video.sim.dataset_build import OutputError, build_dataset

    cfg = resolve_config(args)
    shard = parse_shard(args.shard)
    if args.workers < 1:
        raise CLIError(f"--workers: expected an integer >= 1, got {args.workers}")
    if args.out == "":
        raise CLIError("--out: expected a directory path, got ''")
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
