"""The per-step bookkeeping of a training script: resume position, logs, progress bar, checkpoints, validation.

The loop itself stays in each script (as in diffusers `examples/`): it iterates `epoch_batches`, calls
`end_batch` after each micro-batch and `end_step` after each optimizer step.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Iterable
from typing import Any

import torch
from accelerate import Accelerator
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import save_resolved_config
from smoke_video.train.runtime import resume_position
from smoke_video.train.validation import TRAIN_LOG, VALIDATION_LOG, JsonlLog, record_validation, start_trackers


class Bookkeeping:
    """One run's step counter, wall clock, `train.jsonl` / `validation.jsonl`, progress bar and checkpoints.

    Built after `accelerator.prepare`: it resumes from `--resume_from_checkpoint` (if any), starts the trackers and
    writes the resolved config (`resolved`: extra entries for it). `start` is the script's `time.perf_counter()`
    at launch, so that the recorded wall includes model loading.
    """

    def __init__(
        self, accelerator: Accelerator, args: argparse.Namespace, script: str, start: float, **resolved: Any
    ) -> None:
        self.accelerator, self.args, self.start = accelerator, args, start
        checkpoint = ckpt.find_checkpoint(args.output_dir, args.resume_from_checkpoint)
        state = ckpt.load_checkpoint(accelerator, checkpoint) if checkpoint else None
        self.step, self.first_epoch, self.resume_batches = resume_position(state)
        self.wall_before = float(state.get("wall_seconds", 0.0)) if state else 0.0
        start_trackers(accelerator, args, script.removesuffix(".py"))
        if accelerator.is_main_process:
            save_resolved_config(args, script, **resolved, resumed_from=str(checkpoint))
        keep = self.step if state else None
        self.train_log = JsonlLog(os.path.join(args.output_dir, TRAIN_LOG), keep, accelerator.is_main_process)
        self.val_log = JsonlLog(os.path.join(args.output_dir, VALIDATION_LOG), keep, accelerator.is_main_process)
        self.progress = tqdm(
            range(args.max_train_steps), initial=self.step, desc="steps", disable=not accelerator.is_local_main_process
        )
        self.epoch, self.batch_in_epoch, self.step_loss = self.first_epoch, 0, 0.0

    @property
    def done(self) -> bool:
        """The run has taken `--max_train_steps` optimizer steps."""
        return self.step >= self.args.max_train_steps

    def wall(self) -> float:
        """Seconds of training so far, the runs before a resume included."""
        return self.wall_before + time.perf_counter() - self.start

    def epoch_batches(self, dataloader: DataLoader, epoch: int) -> Iterable:
        """The epoch's batches; the first epoch after a resume skips those its checkpoint had consumed."""
        dataloader.set_epoch(epoch)
        skip = self.resume_batches if epoch == self.first_epoch else 0
        self.epoch, self.batch_in_epoch = epoch, skip
        return self.accelerator.skip_first_batches(dataloader, skip) if skip else dataloader

    def end_batch(self, loss: torch.Tensor) -> bool:
        """Add a micro-batch's loss (mean over processes / accumulation steps); True if it ended an optimizer step."""
        gathered = self.accelerator.gather(loss.detach().reshape(1)).mean().item()
        self.step_loss += gathered / self.args.gradient_accumulation_steps
        self.batch_in_epoch += 1
        return self.accelerator.sync_gradients

    def end_step(self, lr: float, validate: Callable[[int], Any]) -> None:
        """After an optimizer step: count it, log loss / lr / wall, checkpoint and validate when they are due.

        `validate(step)` runs on the main process every `--validation_steps` (not at the last step: the script
        validates the final weights itself).
        """
        self.step += 1
        wall = self.wall()
        self.train_log.append({"step": self.step, "loss": self.step_loss, "lr": lr, "wall": wall})
        self.progress.update(1)
        self.progress.set_postfix(loss=f"{self.step_loss:.4g}")
        self.step_loss = 0.0
        args = self.args
        if self.step % args.checkpointing_steps == 0:
            position = {"epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch, "wall_seconds": wall}
            ckpt.save_checkpoint(self.accelerator, args.output_dir, self.step, position, args.checkpoints_total_limit)
        due = self.step % args.validation_steps == 0 and self.step < args.max_train_steps
        if due and self.accelerator.is_main_process:
            validate(self.step)

    def record_validation(
        self, step: int, values: dict[str, float], images: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """`validation.record_validation` into this run's validation log."""
        return record_validation(self.accelerator, self.val_log, self.args.output_dir, step, values, images)

    def close(self) -> None:
        self.progress.close()
