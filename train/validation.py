"""Run logs of a training script: `train_log.jsonl` (one line per optimizer step) and `validation.jsonl`.

`JsonlLog` appends one JSON object per line; opened on a resumed run it first drops the records after the
checkpoint's step, so a log always describes one uninterrupted run. `record_validation` writes a validation's
metrics to `validation.jsonl`, its images under `OUTPUT/validation/step-N/`, and the metrics to the accelerate
trackers named by `--report_to`. `isolated_rng` keeps validation sampling from moving the training RNG, so a
run resumed from a checkpoint draws the same noise as the uninterrupted run.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import PIL.Image
import torch
from accelerate import Accelerator

from smoke_video.atomic import atomic_write_text


TRAIN_LOG = "train_log.jsonl"
VALIDATION_LOG = "validation.jsonl"
VALIDATION_IMAGES = "validation"


def _jsonable(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().item() if value.numel() == 1 else value.detach().cpu().tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN / inf
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


class JsonlLog:
    """Append-only JSONL file of records with a `step`; `resume_step` keeps the records up to it (None: start over)."""

    def __init__(self, path: str | os.PathLike, resume_step: int | None = None, enabled: bool = True) -> None:
        self.path = Path(path)
        self.enabled = enabled  # False on non-main processes
        if not enabled:
            return
        kept: list[str] = []
        if resume_step is not None and self.path.is_file():
            for line in self.path.read_text().splitlines():
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:  # a line cut by a kill
                    continue
                if record.get("step", math.inf) <= resume_step:
                    kept.append(json.dumps(record))
        atomic_write_text(self.path, "".join(line + "\n" for line in kept))

    def append(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(_jsonable(record), sort_keys=True) + "\n")

    def read(self) -> list[dict[str, Any]]:
        """All records (for tests and reports)."""
        if not self.path.is_file():
            return []
        return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]


def read_jsonl(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of a JSONL log."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


@contextlib.contextmanager
def isolated_rng(device: torch.device | str | None = None) -> Iterator[None]:
    """Fork the CPU (and the device's CUDA) RNG: nothing inside changes the training loop's random draws."""
    device = torch.device(device) if device is not None else torch.device("cpu")
    cuda = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):
        yield


def to_pil(image: torch.Tensor | np.ndarray | PIL.Image.Image) -> PIL.Image.Image:
    """(C, H, W) / (H, W, C) / (H, W) image in [0, 1] (tensor or array), or a PIL image -> PIL."""
    if isinstance(image, PIL.Image.Image):
        return image
    if isinstance(image, torch.Tensor):
        image = image.detach().float().cpu().numpy()
        if image.ndim == 3 and image.shape[0] in (1, 3):
            image = image.transpose(1, 2, 0)  # (H, W, C)
    array = np.asarray(image)
    if array.dtype != np.uint8:
        array = np.round(np.clip(array, 0.0, 1.0) * 255.0).astype(np.uint8)
    if array.ndim == 3 and array.shape[-1] == 1:
        array = array[..., 0]
    return PIL.Image.fromarray(array)


def start_trackers(accelerator: Accelerator, args: Any, project_name: str) -> None:
    """`accelerator.init_trackers` with the run's plain-typed arguments, when `--report_to` names a tracker."""
    if getattr(args, "report_to", "none") == "none" and not accelerator.log_with:
        return
    config = {k: v for k, v in vars(args).items() if isinstance(v, (int, float, str, bool))}  # hparams-safe
    accelerator.init_trackers(project_name, config=config)


def record_validation(
    accelerator: Accelerator,
    log: JsonlLog,
    output_dir: str | os.PathLike,
    step: int,
    metrics: dict[str, float],
    images: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Log one validation: `validation.jsonl` line, PNGs in `validation/step-N/`, and the trackers (`val/...`)."""
    record = {"step": step, **_jsonable(metrics)}
    if accelerator.is_main_process:
        if images:
            folder = Path(output_dir) / VALIDATION_IMAGES / f"step-{step}"
            folder.mkdir(parents=True, exist_ok=True)
            for name, image in images.items():
                to_pil(image).save(folder / f"{name}.png")
            record["images"] = str(folder.relative_to(output_dir))
        log.append(record)
    if accelerator.trackers:
        accelerator.log(
            {f"val/{k}": v for k, v in record.items() if isinstance(v, (int, float)) and k != "step"}, step
        )
    return record
