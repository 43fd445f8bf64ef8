"""The per-step bookkeeping of a training script: resume position, logs, progress bar, checkpoints, validation.

The loop itself stays in each script (as in diffusers `examples/`): it iterates `batches`, calls `end_batch`
after each micro-batch and `end_step` after each optimizer step, and `finish` at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import torch
from accelerate import Accelerator
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import save_resolved_config
from smoke_video.train.runtime import ema_weights, num_epochs, resume_position
from smoke_video.train.validation import (
    TRAIN_LOG,
    VALIDATION_LOG,
    JsonlLog,
    isolated_rng,
    record_validation,
    start_trackers,
)


Averages = Iterable[tuple[Any, Iterable[torch.nn.Parameter]]]  # (EMAModel or None, the parameters it averages)


class Bookkeeping:
    """One run's step counter, wall clock, `train.jsonl` / `validation.jsonl`, progress bar and checkpoints.

    Built after `accelerator.prepare`: it resumes from `--resume_from_checkpoint` (if any), starts the trackers and
    writes the resolved config (`resolved`: extra entries for it). `start` is the script's `time.perf_counter()`
    at launch, so that the recorded wall includes model loading.
    """

    def __init__(
        self, accelerator: Accelerator, args: argparse.Namespace, script: str, start: float, **resolved: Any
    ) -> None:
        self.accelerator, self.args, self.script, self.start = accelerator, args, script, start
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

    def batches(self, dataloader: DataLoader) -> Iterator[Any]:
        """The run's batches, epoch after epoch, until `--max_train_steps` optimizer steps are done; the first epoch
        after a resume skips the batches its checkpoint had consumed."""
        for epoch in range(self.first_epoch, num_epochs(self.args, len(dataloader))):
            if self.done:
                return
            dataloader.set_epoch(epoch)
            skip = self.resume_batches if epoch == self.first_epoch else 0
            self.epoch, self.batch_in_epoch = epoch, skip
            for batch in self.accelerator.skip_first_batches(dataloader, skip) if skip else dataloader:
                yield batch
                if self.done:
                    return

    def end_batch(self, loss: torch.Tensor) -> bool:
        """Add a micro-batch's loss (mean over processes / accumulation steps); True if it ended an optimizer step."""
        gathered = self.accelerator.gather(loss.detach().reshape(1)).mean().item()
        self.step_loss += gathered / self.args.gradient_accumulation_steps
        self.batch_in_epoch += 1
        return self.accelerator.sync_gradients

    def end_step(self, lr: float, validate: Callable[[int], Any], averages: Averages = ()) -> None:
        """After an optimizer step: step the EMAs, count the step, log loss / lr / wall, checkpoint and validate when
        they are due.

        `averages`: (EMAModel or None, the parameters it averages) pairs. `validate(step)` runs on the main process
        every `--validation_steps` (not at the last step: `finish` validates the final weights).
        """
        for ema, parameters in averages:
            if ema is not None:
                ema.step(parameters)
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

    def validate(
        self, step: int, evaluate: Callable[[], tuple[dict[str, float], dict[str, Any]]], averages: Averages = ()
    ) -> dict[str, Any]:
        """`evaluate()` -> (metrics, images) with the EMA weights in place (what final/ gets) and the RNG isolated
        from training's; recorded in `validation.jsonl`, `validation/step-N/` and the trackers."""
        with isolated_rng(self.accelerator.device), contextlib.ExitStack() as stack:
            for ema, parameters in averages:
                stack.enter_context(ema_weights(ema, parameters))
            values, images = evaluate()
        return self.record_validation(step, values, images)

    def finish(
        self,
        save: Callable[[str], None],
        validate: Callable[[int], dict],
        averages: Averages = (),
        **record: Any,
    ) -> None:
        """The end of the run: the EMA weights into the models, a last validation, and final/ (written last, by
        `save(folder)`) with its training.json: the script, `record`'s entries, the arguments, steps, wall, metrics."""
        self.accelerator.wait_for_everyone()
        for ema, parameters in averages:
            if ema is not None:
                ema.copy_to(parameters)
        final_metrics = validate(self.step) if self.accelerator.is_main_process else {}
        training = {
            "script": self.script,
            **record,
            "args": dict(vars(self.args)),
            "steps": self.step,
            "wall_seconds": self.wall(),
            "final_metrics": final_metrics,
        }
        ckpt.save_final(self.accelerator, self.args.output_dir, save, training)
        self.accelerator.end_training()

    def record_validation(
        self, step: int, values: dict[str, float], images: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """`validation.record_validation` into this run's validation log."""
        return record_validation(self.accelerator, self.val_log, self.args.output_dir, step, values, images)

    def close(self) -> None:
        self.progress.close()
