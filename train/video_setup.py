"""What the two video scripts (train_video.py, train_motion_control.py) set up alike: clip arguments, datasets, OMCM.

- `add_video_data_args` / `check_video_data_args`: `--num_frames`, `--sample_stride` (issue 10's calibration:
  stride 4 clips move ~13x more than stride 1 on the tiny data, and only then does ψ matter), `--window_step`,
  `--prompt_dropout`, `--gradient_checkpointing` and the validation-video arguments.
- `video_datasets`: train clips; val windows starting at every stored frame (the fixed-noise loss and G need
  many windows on small data); val clips for the generated videos.
- `new_omcm`: a `MotionControlAdapter` fitted to a U-Net and VAE with zero-initialised output convolutions.
"""

from __future__ import annotations

import argparse

import torch
from diffusers import AutoencoderKL

from smoke_video.models.motion_control_adapter import CONDITIONS, MotionControlAdapter
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.sim.dataset_reader import SmokeDataset


def add_video_data_args(parser: argparse.ArgumentParser) -> None:
    """Clip sampling and validation-video arguments shared by the two video scripts."""
    data = parser.add_argument_group("video clips")
    data.add_argument("--num_frames", type=int, default=None, help="Frames per clip [the dataset's sample_frames].")
    data.add_argument(
        "--sample_stride", type=int, default=None, help="Stored frames between clip frames [the dataset's]."
    )
    data.add_argument("--window_step", type=int, default=None, help="Stored frames between clip starts [half a clip].")
    data.add_argument("--prompt_dropout", type=float, default=0.1, help="Probability of the empty prompt (CFG).")
    data.add_argument("--gradient_checkpointing", action="store_true", help="Trade compute for U-Net memory.")
    val = parser.add_argument_group("video validation")
    val.add_argument("--num_validation_windows", type=int, default=16, help="Val windows in the fixed-noise loss.")
    val.add_argument("--validation_videos", type=int, default=2, help="Val clips generated as videos (0: none).")
    val.add_argument("--validation_inference_steps", type=int, default=25)
    val.add_argument("--validation_guidance_scale", type=float, default=3.0)


def check_video_data_args(args: argparse.Namespace) -> None:
    """Range checks: "name: expected X, got Y"."""
    for name in ("num_frames", "sample_stride", "window_step"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name}: expected an integer >= 1, got {value}")
    if not 0.0 <= args.prompt_dropout < 1.0:
        raise ValueError(f"--prompt_dropout: expected a probability in [0, 1), got {args.prompt_dropout}")
    if args.num_validation_windows < 2 or args.validation_videos < 0 or args.validation_inference_steps < 1:
        raise ValueError(
            "--num_validation_windows / --validation_videos / --validation_inference_steps: expected >= 2, >= 0 "
            f"and >= 1, got {args.num_validation_windows}, {args.validation_videos}, {args.validation_inference_steps}"
        )


def video_datasets(args: argparse.Namespace, max_frames: int) -> tuple[SmokeDataset, SmokeDataset, SmokeDataset]:
    """Train clips, val windows for the loss / G (every stored frame a start), val clips for the videos."""
    train = SmokeDataset(args.data, "video", "train", args.num_frames, args.sample_stride, args.window_step)
    if train.sample_frames > max_frames:
        raise ValueError(
            f"--num_frames: expected at most the motion modules' {max_frames} positions, got {train.sample_frames}"
        )
    frames, stride = train.sample_frames, train.sample_stride
    val_windows = SmokeDataset(args.data, "video", "val", frames, stride, window_step=1)
    val_clips = SmokeDataset(args.data, "video", "val", frames, stride, args.window_step)
    if len(val_windows) < 2:
        raise ValueError(f"--data: expected >= 2 validation windows of {frames} frames, got {len(val_windows)}")
    return train, val_windows, val_clips


def new_omcm(
    adapter_config: dict, unet: UNetMotionControlModel, vae: AutoencoderKL, condition: str, seed: int
) -> MotionControlAdapter:
    """An OMCM with `adapter_config`'s depth, fitted to the U-Net's channels and the VAE's scale, zero output convs.

    The input channels follow `condition` (3 for the ψ colour map, 1 for the sketch); `torch.manual_seed(seed)`
    fixes the weights of its T2I-Adapter body.
    """
    if condition not in CONDITIONS:
        raise ValueError(f"--condition: expected one of {sorted(CONDITIONS)}, got {condition!r}")
    config = {k: v for k, v in adapter_config.items() if not k.startswith("_")}
    config.update(
        channels=list(unet.config.block_out_channels),
        downscale_factor=2 ** (len(vae.config.block_out_channels) - 1),
        in_channels=CONDITIONS[condition],
        zero_output_convs=True,
        condition=condition,
    )
    torch.manual_seed(seed)
    return MotionControlAdapter(**config)
