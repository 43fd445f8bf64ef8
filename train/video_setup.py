"""What the two video scripts (train_video.py, train_motion_control.py) set up alike: clip arguments, datasets, OMCM.

- `add_video_data_args` / `check_video_data_args`: `--num_frames`, `--sample_stride` (a calibration run's finding:
  stride 4 clips move ~13x more than stride 1 on the tiny data, and only then does ψ matter), `--window_step`,
  `--prompt_dropout`, `--gradient_checkpointing` and the validation-video arguments.
- `video_datasets`: train clips; val windows starting at every stored frame (the fixed-noise loss and G need
  many windows on small data); val clips for the generated videos.
- `new_omcm`: a `MotionControlAdapter` fitted to a U-Net and VAE with zero-initialised output convolutions.
- `add_video_model_args` / `apply_video_model_args`: what the video U-Net is trained with and records in its
  config for inference: the noise prior (`--noise_correlation`; `--sampling_noise_correlation` when inference
  should sample with another; `--noise_warp`: its shared part moving along ψ), the first-frame guide
  (`--first_frame_guide`, `--guide_frames_per_unit` measured on the train clips by `measure_guide_frames_per_unit`
  when not given, the physics guide's `--physics_*` settings), the default SDEdit strength of sampling
  (`--sampling_strength`) and the frame-difference loss (`--motion_loss_weight`); the pipeline records the
  default guidance of sampling (`--sampling_guidance_scale`, `sampling_guidance`). What only shapes training:
  `--max_timestep` (timesteps drawn below it: a model sampled from its guide at strength s never sees t > s x T)
  and `--guide_dropout` (clips whose guide is the first frame repeated, so the OMCM must give their motion).
- `wrap_physics_guide`: the train set with each clip's physics guide cached on disk (`PhysicsGuideCache`).
- `video_prediction_type` / `video_schedulers`: the prediction type trained (the base's unless the whole U-Net
  trains) and the DDPM (training) / DDIM (inference) schedulers of it.
- `video_step_inputs`: one training step's encoded batch (prompts dropped, guides dropped) and noise.
- `video_training_record`: what both scripts record in final/training.json about the video options.
"""

from __future__ import annotations

import argparse

import torch
from diffusers import AutoencoderKL, DDIMScheduler, DDPMScheduler
from torch.utils.data import Dataset
from transformers import CLIPTextModel, CLIPTokenizer

from smoke_video.models.motion_control_adapter import CONDITIONS, MotionControlAdapter
from smoke_video.models.unet_motion_control import FIRST_FRAME_GUIDES, UNetMotionControlModel, check_residual_scale
from smoke_video.pipelines.latents import latent_flow, mixed_video_noise, warped_video_noise
from smoke_video.pipelines.pipeline_motion_control_video import DEFAULT_VIDEO_GUIDANCE_SCALE
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import check_guidance_scale
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.video_guide import PhysicsGuideSettings
from smoke_video.train.motion_control_gain import guide_settings
from smoke_video.train.physics_guide_cache import PhysicsGuideCache
from smoke_video.train.video_batch import VideoInputs, drop_prompts, encode_video_batch


PHYSICS_FLAG_HELP = {  # the physics guide's float settings (`PhysicsGuideSettings`), one --physics_<key> flag each
    "guidance": "c of eq. 5.12 [the U-Net's, 0.1]",
    "buoyancy": "buoyancy per unit |E| [the U-Net's, 0.08]",
    "emission": "relaxation rate of the estimated source back to its first-frame colour [the U-Net's, 0.3]",
    "source_threshold": "the source is where |E| >= this fraction of its maximum [the U-Net's, 0.4]",
    "decay": "the smoke's decay rate per unit time [the U-Net's, 0.01]",
}

SWITCH_FLAG_HELP = {  # the U-Net's on/off settings, one --<key> true|false flag each (not given: the U-Net's own)
    "noise_warp": "Move the shared noise along ψ's flow (training and the sampling default) [the U-Net's, false].",
    "guide_residual": "Sampling default saved in the U-Net's config: decode only what sampling changed, on top of "
    "the guide's own frames [the U-Net's, false].",
    "residual_to_guide": "Denoise the clip's residual to its guide's latents, z - z_guide, instead of z (saved in the "
    "U-Net's config; the pipeline adds the guide back) [the U-Net's, false].",
}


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


def add_video_model_args(parser: argparse.ArgumentParser) -> None:
    """Noise prior, first-frame guide and motion loss: the options both video scripts train with."""
    group = parser.add_argument_group("video model: noise prior, first-frame guide, motion loss")
    group.add_argument(
        "--noise_correlation",
        type=float,
        default=None,
        help="Frame correlation of the training noise (PYoCo's mixed prior), saved for inference [the U-Net's, 0].",
    )
    group.add_argument(
        "--sampling_noise_correlation",
        type=float,
        default=None,
        help="Frame correlation the pipelines sample with by default, saved in the U-Net's config, when it differs "
        "from the training value (measured per model: BENCHMARKS.md) [the U-Net's, none: the training value].",
    )
    group.add_argument(
        "--first_frame_guide",
        type=str,
        default=None,
        choices=list(FIRST_FRAME_GUIDES),
        help="First-frame channels: the first frame repeated (static, PIA) or carried along ψ (advected) "
        "[the U-Net's, static].",
    )
    group.add_argument(
        "--guide_frames_per_unit",
        type=float,
        default=None,
        help="Advected guide: video pixels per frame per unit of ψ's flow [the U-Net's if it has an advected guide, "
        "else measured on train clips].",
    )
    for key, help_text in PHYSICS_FLAG_HELP.items():
        group.add_argument(f"--physics_{key}", type=float, default=None, help=f"Physics guide: {help_text}.")
    group.add_argument(
        "--physics_steps_per_frame",
        type=int,
        default=None,
        help="Physics guide: simulator steps per video frame [the U-Net's, else the data's sample stride x its "
        "steps per stored frame].",
    )
    for key, help_text in SWITCH_FLAG_HELP.items():
        group.add_argument(f"--{key}", type=str, default=None, choices=["true", "false"], help=help_text)
    group.add_argument(
        "--sampling_strength",
        type=float,
        default=None,
        help="SDEdit strength the pipelines sample with by default, saved in the U-Net's config [the U-Net's, 1].",
    )
    group.add_argument(
        "--sampling_guidance_scale", type=float, default=None, help="The saved text guidance [the base's, 7.5]."
    )
    group.add_argument(
        "--sampling_num_inference_steps",
        type=int,
        default=None,
        help="Denoising steps the pipelines sample with by default, saved in the U-Net's config (1 with "
        "--sampling_strength 1 and --timestep_spacing trailing: an x0 model's one-step mean) [the U-Net's, 25].",
    )
    group.add_argument(
        "--sampling_residual_scale",
        type=float,
        default=None,
        help="For a --residual_to_guide U-Net: the multiplier of the sampled residual the pipelines apply by "
        "default, saved in its config [the U-Net's, 1].",
    )
    group.add_argument(
        "--max_timestep", type=int, default=None, help="Draw training timesteps below this [all of them]."
    )
    group.add_argument(
        "--min_timestep",
        type=int,
        default=None,
        help="Draw training timesteps at or above this [0]: a model sampled in one step from t = T (an x0 "
        "model's mean) is trained where it is used.",
    )
    group.add_argument(
        "--guide_dropout",
        type=float,
        default=0.0,
        help="Probability that a clip's guide is the first frame repeated (the OMCM alone gives its motion).",
    )
    group.add_argument(
        "--motion_loss_weight",
        type=float,
        default=0.0,
        help="Weight of the frame-difference loss on x0 (objectives.motion_loss) added to the denoising loss.",
    )


def check_video_model_args(args: argparse.Namespace) -> None:
    """Range checks of `add_video_model_args`' options."""
    if args.noise_correlation is not None and not 0.0 <= args.noise_correlation < 1.0:
        raise ValueError(f"--noise_correlation: expected [0, 1), got {args.noise_correlation}")
    if args.sampling_noise_correlation is not None and not 0.0 <= args.sampling_noise_correlation < 1.0:
        raise ValueError(f"--sampling_noise_correlation: expected [0, 1), got {args.sampling_noise_correlation}")
    if not args.motion_loss_weight >= 0.0:
        raise ValueError(f"--motion_loss_weight: expected >= 0, got {args.motion_loss_weight}")
    if args.guide_frames_per_unit is not None and not 0.0 < args.guide_frames_per_unit < 100.0:
        raise ValueError(f"--guide_frames_per_unit: expected (0, 100), got {args.guide_frames_per_unit}")
    if args.sampling_guidance_scale is not None:
        check_guidance_scale(args.sampling_guidance_scale, "--sampling_guidance_scale")
    if args.sampling_strength is not None and not 0.0 <= args.sampling_strength <= 1.0:
        raise ValueError(f"--sampling_strength: expected [0, 1], got {args.sampling_strength}")
    if args.sampling_num_inference_steps is not None and not 1 <= args.sampling_num_inference_steps <= 1000:
        raise ValueError(
            f"--sampling_num_inference_steps: expected an integer in [1, 1000], got {args.sampling_num_inference_steps}"
        )
    if args.sampling_residual_scale is not None:
        check_residual_scale(args.sampling_residual_scale, "--sampling_residual_scale")
    if args.max_timestep is not None and not 1 <= args.max_timestep <= 1000:
        raise ValueError(f"--max_timestep: expected an integer in [1, 1000], got {args.max_timestep}")
    if args.min_timestep is not None:
        high = 1000 if args.max_timestep is None else args.max_timestep
        if not 0 <= args.min_timestep < high:
            raise ValueError(
                f"--min_timestep: expected an integer in [0, {high}) (below --max_timestep), got {args.min_timestep}"
            )
    if not 0.0 <= args.guide_dropout <= 1.0:
        raise ValueError(f"--guide_dropout: expected [0, 1], got {args.guide_dropout}")
    physics = {key: getattr(args, f"physics_{key}") for key in (*PHYSICS_FLAG_HELP, "steps_per_frame")}
    PhysicsGuideSettings(**{k: v for k, v in physics.items() if v is not None})  # range checks, named


def apply_video_model_args(unet: UNetMotionControlModel, args: argparse.Namespace, train: SmokeDataset) -> dict:
    """Record the options in the U-Net's config (what the pipelines read); returns `encode_video_batch` keywords."""
    if args.noise_correlation is not None:
        unet.register_to_config(noise_correlation=args.noise_correlation)
    if args.sampling_noise_correlation is not None:
        unet.register_to_config(sampling_noise_correlation=args.sampling_noise_correlation)
    if args.first_frame_guide is not None:
        previous = getattr(unet.config, "first_frame_guide", "static")
        unet.register_to_config(first_frame_guide=args.first_frame_guide)
        if args.first_frame_guide == "advected" and args.guide_frames_per_unit is None and previous != "advected":
            unet.register_to_config(guide_frames_per_unit=measure_guide_frames_per_unit(train))
    if args.guide_frames_per_unit is not None:
        unet.register_to_config(guide_frames_per_unit=args.guide_frames_per_unit)
    if unet.config.first_frame_guide == "physics":
        settings = dict(getattr(unet.config, "physics_guide", None) or {})
        if "steps_per_frame" not in settings:
            settings["steps_per_frame"] = train.sample_stride * int(train.config.steps_per_frame)
        for key in (*PHYSICS_FLAG_HELP, "steps_per_frame"):
            value = getattr(args, f"physics_{key}")
            if value is not None:
                settings[key] = value
        unet.register_to_config(physics_guide=PhysicsGuideSettings.from_dict(settings).to_dict())
    if args.sampling_strength is not None:
        unet.register_to_config(sampling_strength=args.sampling_strength)
    for key in SWITCH_FLAG_HELP:
        if getattr(args, key) is not None:
            unet.register_to_config(**{key: getattr(args, key) == "true"})
    if args.sampling_num_inference_steps is not None:
        unet.register_to_config(sampling_num_inference_steps=args.sampling_num_inference_steps)
    if args.sampling_residual_scale is not None:
        if not unet.config.residual_to_guide:
            raise ValueError(
                "--sampling_residual_scale: expected a --residual_to_guide true U-Net (it scales the residual to the "
                f"guide such a U-Net samples), got one that samples the video; value {args.sampling_residual_scale}"
            )
        unet.register_to_config(sampling_residual_scale=args.sampling_residual_scale)
    return guide_settings(unet)


def wrap_physics_guide(dataset: SmokeDataset, guide: dict, output_dir: str) -> Dataset:
    """`dataset` itself, or for a physics guide the same clips with their guide cached under `output_dir`."""
    if guide["guide"] != "physics":
        return dataset
    settings = PhysicsGuideSettings.from_dict(dict(guide["physics"]))
    return PhysicsGuideCache(dataset, settings, output_dir, dataset.sample_frames)


def training_noise(
    unet: UNetMotionControlModel, latents: torch.Tensor, psi: torch.Tensor, scale_factor: int
) -> torch.Tensor:
    """The noise a training step adds: the U-Net's mixed prior, warped along the clip's ψ (B, H, W) if `noise_warp`."""
    config = getattr(unet, "module", unet).config
    correlation = float(config.noise_correlation)
    shape = tuple(latents.shape)
    if not getattr(config, "noise_warp", False):
        return mixed_video_noise(shape, correlation, device=latents.device)
    guide = getattr(config, "first_frame_guide", "static")
    if guide == "physics":
        per_frame = float(PhysicsGuideSettings.from_dict(dict(config.physics_guide or {})).steps_per_frame)
    else:
        per_frame = float(getattr(config, "guide_frames_per_unit", 1.0))
    flow = latent_flow(psi.float().cpu(), per_frame, scale_factor)
    return warped_video_noise(shape, correlation, flow, device=latents.device)


def random_rows(batch_size: int, probability: float) -> torch.Tensor | None:
    """(B,) bool, each True with `probability` (from the global RNG, restored on resume); None when never: the clips
    whose guide is dropped (`--guide_dropout`) or that are mirrored (`--mirror_probability`) this step."""
    if probability <= 0.0:
        return None
    return torch.rand(batch_size) < probability


def measure_guide_frames_per_unit(dataset: SmokeDataset, max_clips: int = 64) -> float:
    """Video pixels per frame per unit of ψ's flow: optical flow of `max_clips` train clips fitted to their ψ's flow."""
    from smoke_video.eval.motion import optical_flow, psi_flow_for_pairs, smoke_mask, to_gray_u8
    from smoke_video.psi_advection import measure_frames_per_unit

    flows, targets, masks = [], [], []
    step = max(1, len(dataset) // max_clips)
    for index in range(0, len(dataset), step)[:max_clips]:
        sample = dataset[index]
        video = ((sample["video"].permute(0, 2, 3, 1).numpy() + 1.0) / 2.0).clip(0.0, 1.0)  # (F, H, W, 3)
        gray = to_gray_u8(video)
        flows.append(optical_flow(gray))
        targets.append(psi_flow_for_pairs(sample["psi"][:1, 0].numpy(), *gray.shape))
        masks.append(smoke_mask(gray)[:-1])
    return measure_frames_per_unit(flows, targets, masks)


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


def video_prediction_type(requested: str | None, base: str, base_frozen: bool, base_name: str, unfreeze: str) -> str:
    """`--prediction_type`, or the base's; a base that stays frozen cannot change what it predicts."""
    prediction_type = requested or base
    if prediction_type != base and base_frozen:
        raise ValueError(
            f"--prediction_type: expected {base_name} {base!r} unless {unfreeze} (a frozen U-Net cannot change what "
            f"it predicts), got {prediction_type!r}"
        )
    return prediction_type


def video_schedulers(
    scheduler_config: dict, prediction_type: str, timestep_spacing: str | None = None
) -> tuple[DDPMScheduler, DDIMScheduler]:
    """The training (DDPM) and inference (DDIM) schedulers of the base's config with `prediction_type`; the
    inference one saved with the stage, with `timestep_spacing` when given (else the base's)."""
    spacing = {} if timestep_spacing is None else {"timestep_spacing": timestep_spacing}
    return (
        DDPMScheduler.from_config(scheduler_config, prediction_type=prediction_type),
        DDIMScheduler.from_config(scheduler_config, prediction_type=prediction_type, **spacing),
    )


def video_step_inputs(
    batch: dict,
    args: argparse.Namespace,
    vae: AutoencoderKL,
    tokenizer: CLIPTokenizer,
    text_encoder: CLIPTextModel,
    unet: UNetMotionControlModel,
    guide: dict,
    condition: str | None = None,
) -> tuple[VideoInputs, torch.Tensor]:
    """One training step's inputs: prompts dropped (`--prompt_dropout`), guides dropped (`--guide_dropout`), the
    batch encoded (with the OMCM's `condition` when given) and the noise of `training_noise` (all from the global
    RNG, in this order, so a resume draws the same)."""
    prompts = drop_prompts(batch["prompt"], args.prompt_dropout)
    static_rows = random_rows(len(prompts), args.guide_dropout)
    inputs = encode_video_batch(
        batch, vae, tokenizer, text_encoder, condition, prompts, static_rows=static_rows, **guide
    )
    scale_factor = 2 ** (len(vae.config.block_out_channels) - 1)
    noise = training_noise(unet, inputs.latents, batch["psi"][:, 0, 0], scale_factor)
    return inputs, noise


def video_training_record(unet: UNetMotionControlModel, guide: dict, args: argparse.Namespace) -> dict:
    """The video options final/training.json records: the noise prior, the first-frame guide, the motion loss."""
    config = getattr(unet, "module", unet).config
    return {
        "noise_correlation": float(config.noise_correlation),
        "first_frame_guide": guide,
        "motion_loss_weight": args.motion_loss_weight,
    }


def sampling_guidance(args: argparse.Namespace, base: float = DEFAULT_VIDEO_GUIDANCE_SCALE) -> float:
    """The `sampling_guidance_scale` final/ records: `--sampling_guidance_scale`, else the base pipeline's."""
    return base if args.sampling_guidance_scale is None else args.sampling_guidance_scale
