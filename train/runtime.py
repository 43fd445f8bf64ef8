"""The accelerate plumbing every training script repeats: accelerator, data loader, optimizer and LR schedule.

- `make_accelerator`: `Accelerator(project_config=ProjectConfiguration(...))` with gradient accumulation, mixed
  precision, trackers, and accelerate's seedable sampler (data order = f(seed, epoch), the same on every process
  and after a resume).
- `make_dataloader`: a shuffling `DataLoader` with its own seeded generator, so iterating it never draws from
  the global RNG that the training noise comes from.
- `make_optimizer` / `make_lr_scheduler`: AdamW and diffusers' `get_scheduler` (warm-up + cosine by default),
  stepped once per process per optimizer step as diffusers' examples count it; `prepare_training` makes both and
  hands them, the trained model and the data loader to `accelerator.prepare`.
- `resume_position`: where the loop continues after `load_checkpoint`.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
from collections.abc import Iterable, Iterator
from typing import Any

import torch
from accelerate import Accelerator
from accelerate.utils import DataLoaderConfiguration, ProjectConfiguration, set_seed
from torch.utils.data import DataLoader, Dataset

from smoke_video.threads import set_torch_threads
from smoke_video.train.args import warmup_steps


def make_accelerator(args: argparse.Namespace) -> Accelerator:
    """An `Accelerator` for `args` (output_dir, gradient_accumulation_steps, mixed_precision, report_to, seed), with
    every RNG seeded from `args.seed` (accelerate's `set_seed`) before the script builds anything."""
    set_torch_threads(args.threads)
    project_config = ProjectConfiguration(
        project_dir=args.output_dir, logging_dir=os.path.join(args.output_dir, "logs")
    )
    accelerator = Accelerator(
        gradient_accumulation_steps=args.gradient_accumulation_steps,
        mixed_precision=args.mixed_precision,
        log_with=None if args.report_to == "none" else args.report_to,
        project_config=project_config,
        dataloader_config=DataLoaderConfiguration(use_seedable_sampler=True, data_seed=args.seed),
    )
    logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s", level=logging.WARNING)
    if args.mixed_precision == "fp16" and accelerator.device.type == "cpu":
        raise ValueError("--mixed_precision: expected 'no' or 'bf16' on CPU, got 'fp16' (CPU has no fp16 autocast)")
    set_seed(args.seed)
    return accelerator


def make_dataloader(dataset: Dataset, args: argparse.Namespace, shuffle: bool = True) -> DataLoader:
    """Batches of `args.train_batch_size`, shuffled from a generator seeded with `args.seed`; incomplete last batch dropped."""
    if len(dataset) < args.train_batch_size:
        raise ValueError(
            f"--train_batch_size: expected at most the {len(dataset)} training samples of {args.data}, "
            f"got {args.train_batch_size}"
        )
    return DataLoader(
        dataset,
        batch_size=args.train_batch_size,
        shuffle=shuffle,
        drop_last=True,
        num_workers=args.dataloader_num_workers,
        generator=torch.Generator().manual_seed(args.seed),
        persistent_workers=args.dataloader_num_workers > 0,
    )


def make_optimizer(
    parameters: Iterable[torch.nn.Parameter] | list[dict], args: argparse.Namespace
) -> torch.optim.AdamW:
    """AdamW (Loshchilov & Hutter 2019) with the script's learning rate, betas, weight decay and epsilon."""
    return torch.optim.AdamW(
        parameters,
        lr=args.learning_rate,
        betas=(args.adam_beta1, args.adam_beta2),
        weight_decay=args.adam_weight_decay,
        eps=args.adam_epsilon,
    )


def make_lr_scheduler(
    optimizer: torch.optim.Optimizer, args: argparse.Namespace, accelerator: Accelerator
) -> torch.optim.lr_scheduler.LRScheduler:
    """diffusers' `get_scheduler(args.lr_scheduler)`: linear warm-up, then the schedule to `max_train_steps`."""
    from diffusers.optimization import get_scheduler

    return get_scheduler(
        args.lr_scheduler,
        optimizer=optimizer,
        num_warmup_steps=warmup_steps(args) * accelerator.num_processes,
        num_training_steps=args.max_train_steps * accelerator.num_processes,
    )


def prepare_training(
    accelerator: Accelerator,
    model: torch.nn.Module,
    parameters: Iterable[torch.nn.Parameter] | list[dict],
    train_dataloader: DataLoader,
    args: argparse.Namespace,
    ema: Any | None = None,
) -> tuple[torch.nn.Module, torch.optim.Optimizer, DataLoader, Any]:
    """(model, optimizer, data loader, LR schedule) after `accelerator.prepare`: AdamW over `parameters` and its
    schedule (`make_optimizer`, `make_lr_scheduler`); the EMA of the weights, if any, moved to the device."""
    optimizer = make_optimizer(parameters, args)
    lr_scheduler = make_lr_scheduler(optimizer, args, accelerator)
    prepared = accelerator.prepare(model, optimizer, train_dataloader, lr_scheduler)
    if ema is not None:
        ema.to(accelerator.device)
    return prepared


def num_epochs(args: argparse.Namespace, batches_per_epoch: int) -> int:
    """Epochs needed for `max_train_steps` optimizer steps (a partial accumulation at an epoch's end steps too)."""
    steps_per_epoch = math.ceil(batches_per_epoch / args.gradient_accumulation_steps)
    return math.ceil(args.max_train_steps / steps_per_epoch)


def resume_position(state: dict | None) -> tuple[int, int, int]:
    """(global_step, epoch, batches of that epoch already consumed) from a checkpoint's training_state.json."""
    if state is None:
        return 0, 0, 0
    return int(state["global_step"]), int(state["epoch"]), int(state["batch_in_epoch"])


def freeze(models: Iterable[torch.nn.Module], device: torch.device | str) -> None:
    """Frozen models in eval mode on `device` (the parts a script trains around)."""
    for model in models:
        model.requires_grad_(False)
        model.eval()
        model.to(device)


def trainable_parameters(model: torch.nn.Module) -> list[torch.nn.Parameter]:
    """The parameters with `requires_grad` (frozen ones stay out of the optimizer and the EMA)."""
    return [p for p in model.parameters() if p.requires_grad]


@contextlib.contextmanager
def ema_weights(ema: Any | None, parameters: Iterable[torch.nn.Parameter]) -> Iterator[None]:
    """Inside: `parameters` hold the EMA weights (for validation); afterwards the training weights again."""
    if ema is None:
        yield
        return
    parameters = list(parameters)
    ema.store(parameters)
    ema.copy_to(parameters)
    try:
        yield
    finally:
        ema.restore(parameters)


def optimizer_step(
    accelerator: Accelerator,
    loss: torch.Tensor,
    parameters: Iterable[torch.nn.Parameter],
    optimizer: torch.optim.Optimizer,
    lr_scheduler: Any,
    max_grad_norm: float,
) -> None:
    """Inside `accelerator.accumulate`: backward, clip the gradients at a sync step (max_grad_norm > 0), step the
    optimizer and the schedule, zero the gradients."""
    accelerator.backward(loss)
    if accelerator.sync_gradients and max_grad_norm > 0:
        accelerator.clip_grad_norm_(parameters, max_grad_norm)
    optimizer.step()
    lr_scheduler.step()
    optimizer.zero_grad()
