"""Command-line arguments shared by the training scripts, `--config FILE.yaml|json` loading and the saved config.

Every script builds its parser from `add_common_args` plus its own group (`script_parser`) and parses with
`parse_with_config`: a config file's keys are argument dest names (`learning_rate`, not `--learning-rate`);
anything also given on the command line wins. The resolved arguments are written to `OUTPUT/train_config.json` (`save_resolved_config`)
with the git commit and the dataset config's hash under `_`-prefixed keys, so that file works as `--config` again.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from smoke_video.atomic import atomic_write_text


TRAIN_CONFIG = "train_config.json"
MIXED_PRECISION = ("no", "fp16", "bf16")
LR_SCHEDULERS = ("linear", "cosine", "cosine_with_restarts", "polynomial", "constant", "constant_with_warmup")


def script_parser(description: str, group: str) -> tuple[argparse.ArgumentParser, argparse._ArgumentGroup]:
    """A training script's parser: the common arguments (`add_common_args`) and the group for its own."""
    parser = argparse.ArgumentParser(description=description)
    add_common_args(parser)
    return parser, parser.add_argument_group(group)


def add_common_args(parser: argparse.ArgumentParser) -> None:
    """The arguments every training script takes (docs/training.md); scripts `set_defaults` their own values."""
    io = parser.add_argument_group("data and output")
    io.add_argument("--config", type=str, default=None, help="YAML/JSON file of any of these arguments (CLI wins).")
    io.add_argument("--data", type=str, default=None, help="Dataset root written by `smoke-video build-dataset`.")
    io.add_argument("--output_dir", type=str, default=None, help="Where checkpoints, logs and final/ go.")
    io.add_argument("--model_preset", type=str, default="tiny", help="Architecture preset (pipelines/presets.py).")
    io.add_argument("--seed", type=int, default=0, help="Seed of weights, data order and noise.")

    opt = parser.add_argument_group("optimisation (AdamW, warm-up + schedule, gradient clipping)")
    opt.add_argument("--train_batch_size", type=int, default=16, help="Samples per device per micro-batch.")
    opt.add_argument("--gradient_accumulation_steps", type=int, default=1, help="Micro-batches per optimizer step.")
    opt.add_argument("--learning_rate", type=float, default=1e-3, help="Peak learning rate.")
    opt.add_argument("--lr_scheduler", type=str, default="cosine", choices=LR_SCHEDULERS)
    opt.add_argument(
        "--lr_warmup_steps", type=int, default=None, help="Linear warm-up steps [5 %% of --max_train_steps]."
    )
    opt.add_argument("--adam_beta1", type=float, default=0.9)
    opt.add_argument("--adam_beta2", type=float, default=0.999)
    opt.add_argument("--adam_weight_decay", type=float, default=1e-2)
    opt.add_argument("--adam_epsilon", type=float, default=1e-8)
    opt.add_argument("--max_grad_norm", type=float, default=1.0, help="Gradient clipping norm (0: off).")
    opt.add_argument("--max_train_steps", type=int, default=1000, help="Optimizer steps in all.")
    opt.add_argument("--use_ema", action="store_true", help="Keep an EMA of the trained weights (final/ gets it).")
    opt.add_argument("--ema_decay", type=float, default=0.999, help="EMA decay (with diffusers' warm-up of it).")

    run = parser.add_argument_group("precision and performance")
    run.add_argument("--mixed_precision", type=str, default="no", choices=MIXED_PRECISION)
    run.add_argument("--dataloader_num_workers", type=int, default=0)
    run.add_argument("--threads", type=int, default=1, help="torch.set_num_threads per process (one per core).")

    ckpt = parser.add_argument_group("checkpointing")
    ckpt.add_argument("--checkpointing_steps", type=int, default=500, help="Save checkpoint-N every N steps.")
    ckpt.add_argument("--checkpoints_total_limit", type=int, default=2, help="Keep at most this many checkpoints.")
    ckpt.add_argument(
        "--resume_from_checkpoint",
        type=str,
        default=None,
        help='"latest" or a checkpoint-N path; "latest" with none there starts afresh.',
    )
    ckpt.add_argument(
        "--allow_changed_args",
        action="store_true",
        help="Resume even where the arguments differ from the checkpoint's run (refused otherwise); the changes "
        "are recorded, with the step they apply from, in train_config.json and final/training.json.",
    )

    val = parser.add_argument_group("validation and logging")
    val.add_argument("--validation_steps", type=int, default=500, help="Validate every N steps (and at the end).")
    val.add_argument(
        "--report_to", type=str, default="none", help='accelerate tracker ("tensorboard", ...) or "none".'
    )


def _coerce(action: argparse.Action, key: str, value: Any, source: str) -> Any:
    """A config value checked (and converted) the way argparse treats the same value on the command line."""
    if value is None:
        return None
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        if not isinstance(value, bool):
            raise ValueError(f"{source}: {key}: expected true or false, got {value!r}")
        return value
    if action.type in (int, float) and not isinstance(value, bool):
        try:
            converted = action.type(value)
        except (TypeError, ValueError):
            converted = None
        if converted is None or (action.type is int and isinstance(value, float) and value != converted):
            raise ValueError(f"{source}: {key}: expected {action.type.__name__}, got {value!r}")
        value = converted
    elif action.type is str and not isinstance(value, str):
        value = str(value)
    if action.choices is not None and value not in action.choices:
        raise ValueError(f"{source}: {key}: expected one of {list(action.choices)}, got {value!r}")
    return value


def load_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """A YAML (.yaml/.yml) or JSON mapping; `_`-prefixed keys (metadata of a saved train_config.json) dropped."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"--config: expected an existing .yaml/.yml/.json file, got {path!r}")
    with open(path, encoding="utf-8") as f:
        if path.endswith((".yaml", ".yml")):
            import yaml

            loaded = yaml.safe_load(f)
        elif path.endswith(".json"):
            loaded = json.load(f)
        else:
            raise ValueError(f"--config: expected a .yaml, .yml or .json file, got {path!r}")
    if not isinstance(loaded, dict):
        raise ValueError(f"--config {path}: expected a mapping of argument names, got {type(loaded).__name__}")
    return {k: v for k, v in loaded.items() if not str(k).startswith("_")}


def parse_with_config(
    parser: argparse.ArgumentParser, argv: list[str] | None = None, required: tuple[str, ...] = ("data", "output_dir")
) -> argparse.Namespace:
    """Parse `argv` with `--config` values as defaults (the command line wins); check `required` dests are set."""
    pre, _ = parser.parse_known_args(argv)
    if pre.config is not None:
        actions = {a.dest: a for a in parser._actions if a.dest not in ("help", "config")}
        config = load_config_file(pre.config)
        unknown = sorted(set(config) - set(actions))
        if unknown:
            raise ValueError(f"--config {pre.config}: expected argument names of this script, got unknown {unknown}")
        parser.set_defaults(**{k: _coerce(actions[k], k, v, f"--config {pre.config}") for k, v in config.items()})
    args = parser.parse_args(argv)
    missing = [f"--{name}" for name in required if getattr(args, name, None) in (None, "")]
    if missing:
        parser.error(f"expected {', '.join(missing)} (on the command line or in --config), got none")
    check_common_args(args)
    return args


def check_common_args(args: argparse.Namespace) -> None:
    """Range checks of the common arguments: "name: expected X, got Y"."""
    positive = ("train_batch_size", "gradient_accumulation_steps", "max_train_steps", "threads")
    positive += ("checkpointing_steps", "validation_steps")
    for name in positive:
        value = getattr(args, name)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"--{name}: expected an integer >= 1, got {value!r}")
    if args.checkpoints_total_limit is not None and args.checkpoints_total_limit < 1:
        raise ValueError(f"--checkpoints_total_limit: expected >= 1, got {args.checkpoints_total_limit}")
    if args.lr_warmup_steps is not None and args.lr_warmup_steps < 0:
        raise ValueError(f"--lr_warmup_steps: expected >= 0, got {args.lr_warmup_steps}")
    if not args.learning_rate > 0:
        raise ValueError(f"--learning_rate: expected > 0, got {args.learning_rate}")
    if not 0.0 < args.ema_decay < 1.0:
        raise ValueError(f"--ema_decay: expected 0 < decay < 1, got {args.ema_decay}")
    if args.dataloader_num_workers < 0:
        raise ValueError(f"--dataloader_num_workers: expected >= 0, got {args.dataloader_num_workers}")


def warmup_steps(args: argparse.Namespace) -> int:
    """--lr_warmup_steps, or 5 % of --max_train_steps when unset."""
    if args.lr_warmup_steps is not None:
        return args.lr_warmup_steps
    return max(1, round(0.05 * args.max_train_steps))


def git_commit() -> str | None:
    """HEAD of the repository this package runs from (None outside a git checkout)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def dataset_config_hash(data: str | os.PathLike | None) -> str | None:
    """sha256 of the dataset's config.json (canonical JSON), None without one."""
    if data is None:
        return None
    path = Path(data) / "config.json"
    if not path.is_file():
        return None
    canonical = json.dumps(json.loads(path.read_text()), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


# Arguments that may differ between a run and its resumption: where things are and how they are run, not what is
# trained (a moved dataset is compared by its config's hash, `_dataset_config_sha256`).
RESUME_FREE_ARGS = frozenset(
    {"config", "data", "output_dir", "resume_from_checkpoint", "allow_changed_args", "threads",
     "dataloader_num_workers", "report_to", "checkpointing_steps", "checkpoints_total_limit"}
)  # fmt: skip
ARG_CHANGES = "_arg_changes"


def changed_args(previous: dict[str, Any], current: dict[str, Any]) -> dict[str, list[Any]]:
    """{name: [old, new]} of the training arguments (and the dataset's config hash) that differ."""
    keys = {k for k in {*previous, *current} if not k.startswith("_") and k not in RESUME_FREE_ARGS}
    keys.add("_dataset_config_sha256")
    absent = "<absent>"
    return {
        k: [previous.get(k, absent), current.get(k, absent)]
        for k in sorted(keys)
        if previous.get(k, absent) != current.get(k, absent)
    }


def check_resumed_args(args: argparse.Namespace, record: dict[str, Any], resumed_from: str | None) -> list[dict]:
    """On a resume: the arguments must be the run's own (train_config.json of the output folder), unless
    `--allow_changed_args`; returns the run's list of changes, this one appended ({"from_step", "changed"})."""
    from smoke_video.train.checkpointing import checkpoint_step

    path = os.path.join(args.output_dir, TRAIN_CONFIG)
    step = checkpoint_step(resumed_from) if resumed_from not in (None, "None") else None
    if step is None or not os.path.isfile(path):
        return []
    try:
        with open(path, encoding="utf-8") as f:
            previous = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return []  # an unreadable record: nothing to compare with (the checkpoint itself loaded)
    history = list(previous.get(ARG_CHANGES) or [])
    changes = changed_args(previous, record)
    if not changes:
        return history
    said = ", ".join(f"{k.lstrip('_')}: {old!r} -> {new!r}" for k, (old, new) in changes.items())
    if not getattr(args, "allow_changed_args", False):
        raise ValueError(
            f"--resume_from_checkpoint: expected the arguments {os.path.basename(resumed_from)} was trained with, "
            f"got changed {said} (rerun with the run's own arguments, pass --allow_changed_args to continue with "
            f"the new ones from step {step}, or use another --output_dir)"
        )
    return [*history, {"from_step": step, "changed": changes}]


def save_resolved_config(args: argparse.Namespace, script: str, **extra: Any) -> dict[str, Any]:
    """Write OUTPUT/train_config.json: the resolved arguments, plus `_config` (the file they came from), `_script`,
    `_git_commit`, `_dataset_config_sha256` and `extra` as `_`-prefixed keys (which `--config` ignores).

    On a resume (`resumed_from` a checkpoint-N path) the arguments are compared with the file's previous contents
    first (`check_resumed_args`): a difference is a ValueError unless `--allow_changed_args`, and the changes so
    allowed are kept, with their step, under `_arg_changes` (and `save_final` copies them into training.json)."""
    resolved = {k: v for k, v in vars(args).items() if k != "config"}
    record = {
        **resolved,
        "_config": args.config,
        "_script": script,
        "_git_commit": git_commit(),
        "_dataset_config_sha256": dataset_config_hash(args.data),
        **{f"_{k}": v for k, v in extra.items()},
    }
    history = check_resumed_args(args, record, extra.get("resumed_from"))
    if history:
        record[ARG_CHANGES] = history
    os.makedirs(args.output_dir, exist_ok=True)
    atomic_write_text(os.path.join(args.output_dir, TRAIN_CONFIG), json.dumps(record, indent=2, sort_keys=True) + "\n")
    return record
