"""Resumable training state: accelerate `save_state` / `load_state` with `save_pretrained` folders inside.

`checkpoint-N/` holds accelerate's optimizer, scheduler, sampler and RNG states, one `save_pretrained` folder per
trained model (and `<name>_ema/` per EMA), written by the hooks of `register_checkpoint_hooks` as diffusers'
examples do, and `training_state.json` (optimizer step, epoch, batches of that epoch already consumed) so that a
resumed run continues with the very next batch. Checkpoints are written to `checkpoint-N.tmp/` and renamed, so
a `checkpoint-N/` is always complete; `final/` is published the same way (`save_final`) and written last.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator

from smoke_video import provenance
from smoke_video.atomic import atomic_write_text


logger = logging.getLogger(__name__)

CHECKPOINT_PREFIX = "checkpoint-"
TRAINING_STATE = "training_state.json"
FINAL = "final"
TRAINING_JSON = "training.json"
_CHECKPOINT = re.compile(rf"^{CHECKPOINT_PREFIX}(\d+)$")

SaveFn = Callable[[torch.nn.Module, str], None]  # (unwrapped model, folder)
LoadFn = Callable[[torch.nn.Module, str], None]  # (unwrapped model, folder): load in place


def save_model_pretrained(model: torch.nn.Module, folder: str) -> None:
    """Default saver: the model's own `save_pretrained` (diffusers `ModelMixin`, transformers `PreTrainedModel`)."""
    model.save_pretrained(folder)


def load_model_pretrained(model: torch.nn.Module, folder: str) -> None:
    """Default loader, as diffusers' examples: `from_pretrained` the folder, then copy config and weights in place."""
    loaded = type(model).from_pretrained(folder)
    if hasattr(model, "register_to_config"):
        model.register_to_config(**loaded.config)
    model.load_state_dict(loaded.state_dict())
    del loaded


@dataclass
class CheckpointedModel:
    """One trained model of a script: its folder name inside checkpoint-N/ and how it is saved and loaded."""

    model: torch.nn.Module  # the unwrapped model (as built, before `accelerator.prepare`)
    save: SaveFn = save_model_pretrained
    load: LoadFn = load_model_pretrained
    # diffusers `EMAModel` of all the saved model's parameters, built with model_cls and model_config; saved as
    # `<name>_ema/`. An EMA of a subset (LoRA, a partly frozen model) goes to `accelerator.register_for_checkpointing`.
    ema: Any | None = None


def register_checkpoint_hooks(accelerator: Accelerator, models: dict[str, CheckpointedModel]) -> None:
    """Make `save_state` / `load_state` write / read each model as a `save_pretrained` folder named by its key."""

    def match(model: torch.nn.Module) -> str | None:
        unwrapped = accelerator.unwrap_model(model)
        return next((name for name, entry in models.items() if entry.model is unwrapped), None)

    def save_hook(prepared: list[torch.nn.Module], weights: list[dict], output_dir: str) -> None:
        handled = [i for i, model in enumerate(prepared) if match(model) is not None]
        if accelerator.is_main_process:
            for i in handled:
                name = match(prepared[i])
                entry = models[name]
                entry.save(accelerator.unwrap_model(prepared[i]), os.path.join(output_dir, name))
                if entry.ema is not None:  # builds a model (random init): keep the training RNG untouched
                    with torch.random.fork_rng(devices=[]):
                        entry.ema.save_pretrained(os.path.join(output_dir, f"{name}_ema"))
        for i in reversed(handled):  # accelerate writes what is left in `weights` itself
            if i < len(weights):
                weights.pop(i)

    def load_hook(prepared: list[torch.nn.Module], input_dir: str) -> None:
        handled = [i for i, model in enumerate(prepared) if match(model) is not None]
        for i in handled:
            name = match(prepared[i])
            entry = models[name]
            entry.load(accelerator.unwrap_model(prepared[i]), os.path.join(input_dir, name))
            if entry.ema is not None:
                load_ema(entry.ema, os.path.join(input_dir, f"{name}_ema"), entry.ema.model_cls)
                entry.ema.to(accelerator.device)
        for i in reversed(handled):
            prepared.pop(i)

    accelerator.register_save_state_pre_hook(save_hook)
    accelerator.register_load_state_pre_hook(load_hook)


def load_ema(ema: Any, folder: str, model_cls: type) -> None:
    """Load an `EMAModel` saved with its `save_pretrained` (weights = shadow parameters, decay state in the config)."""
    model = model_cls.from_pretrained(folder)
    config = model_cls.load_config(folder)
    keys = ("decay", "min_decay", "optimization_step", "update_after_step", "use_ema_warmup", "inv_gamma", "power")
    shadow = [p.detach().clone() for p in model.parameters()]
    if len(shadow) != len(ema.shadow_params):
        raise ValueError(f"{folder}: expected an EMA of {len(ema.shadow_params)} tensors, got {len(shadow)}")
    ema.load_state_dict({**{k: config[k] for k in keys if k in config}, "shadow_params": shadow})


def checkpoint_step(path: str | os.PathLike) -> int | None:
    """N of a `checkpoint-N` folder name, None for anything else (including `checkpoint-N.tmp`)."""
    found = _CHECKPOINT.match(Path(path).name)
    return int(found.group(1)) if found else None


def list_checkpoints(output_dir: str | os.PathLike) -> list[Path]:
    """Complete `checkpoint-N/` folders of `output_dir`, oldest first."""
    root = Path(output_dir)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if p.is_dir() and checkpoint_step(p) is not None]
    return sorted(found, key=checkpoint_step)


def find_checkpoint(output_dir: str | os.PathLike, resume_from_checkpoint: str | None) -> Path | None:
    """The checkpoint to resume from: None (fresh run), "latest" (newest, or None if there is none) or a path."""
    if resume_from_checkpoint is None:
        return None
    if resume_from_checkpoint == "latest":
        found = list_checkpoints(output_dir)
        return found[-1] if found else None
    path = Path(resume_from_checkpoint)
    if not path.is_absolute() and not path.exists():
        path = Path(output_dir) / path
    if not path.is_dir() or checkpoint_step(path) is None or not (path / TRAINING_STATE).is_file():
        raise ValueError(
            f"--resume_from_checkpoint: expected 'latest' or a complete checkpoint-N folder, got {resume_from_checkpoint!r}"
        )
    return path


def _publish_dir(tmp: Path, final: Path) -> None:
    """Rename a finished `tmp` folder onto `final` (an older `final` is moved aside first, then removed)."""
    old = final.with_name(final.name + ".old")
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old)


def save_checkpoint(
    accelerator: Accelerator,
    output_dir: str | os.PathLike,
    global_step: int,
    state: dict[str, Any],
    total_limit: int | None = None,
) -> Path:
    """`accelerator.save_state` into checkpoint-N.tmp/ + training_state.json, rename to checkpoint-N/, rotate.

    All processes must call it (accelerate saves each process's RNG state). `state` is the loop position
    (`epoch`, `batch_in_epoch`, ...), read back by `load_checkpoint`. Only after the new checkpoint is complete
    are the oldest removed, keeping `total_limit`.
    """
    root = Path(output_dir)
    final = root / f"{CHECKPOINT_PREFIX}{global_step}"
    tmp = root / f"{final.name}.tmp"
    if accelerator.is_main_process and tmp.exists():
        shutil.rmtree(tmp)
    accelerator.wait_for_everyone()
    accelerator.save_state(str(tmp))
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        atomic_write_text(tmp / TRAINING_STATE, json.dumps({"global_step": global_step, **state}, indent=2) + "\n")
        _publish_dir(tmp, final)
        if total_limit is not None:
            for stale in list_checkpoints(root)[:-total_limit]:
                logger.info("removing old checkpoint %s", stale)
                shutil.rmtree(stale)
        for leftover in root.glob(f"{CHECKPOINT_PREFIX}*.tmp"):  # of a run killed while saving
            shutil.rmtree(leftover, ignore_errors=True)
    accelerator.wait_for_everyone()
    return final


def load_checkpoint(accelerator: Accelerator, path: str | os.PathLike) -> dict[str, Any]:
    """`accelerator.load_state(path)` (models through the hooks); returns its training_state.json."""
    path = Path(path)
    accelerator.load_state(str(path))
    return json.loads((path / TRAINING_STATE).read_text())


def _arg_changes(output_dir: str | os.PathLike) -> dict[str, Any]:
    """{"arg_changes": [...]} when the run was resumed with other arguments (train_config.json records them)."""
    path = Path(output_dir) / "train_config.json"
    try:
        changes = json.loads(path.read_text()).get("_arg_changes")
    except (OSError, ValueError, AttributeError):
        return {}
    return {"arg_changes": changes} if changes else {}


def save_final(
    accelerator: Accelerator,
    output_dir: str | os.PathLike,
    save: Callable[[str], None],
    training: dict[str, Any],
) -> Path | None:
    """Write OUTPUT/final/ atomically (final.tmp/ then rename) on the main process: `save(folder)` + training.json."""
    final = Path(output_dir) / FINAL
    accelerator.wait_for_everyone()
    if accelerator.is_main_process:
        tmp = final.with_name(FINAL + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        save(str(tmp))
        training = {**training, **_arg_changes(output_dir)}
        atomic_write_text(tmp / TRAINING_JSON, json.dumps(training, indent=2, sort_keys=True, default=str) + "\n")
        facts = {k: training[k] for k in ("script", "steps", "task", "target") if k in training}
        provenance.write(tmp, "training-run", **json.loads(json.dumps(facts, default=str)))
        _publish_dir(tmp, final)
    accelerator.wait_for_everyone()
    return final
