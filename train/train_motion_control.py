"""Train the OMCM (MotionCtrl's Object Motion Control Module) of the video model on ψ colour maps (Dissertation §7.1.3).

    accelerate launch train/train_motion_control.py --video_pipeline OUT/video/final --data DATA \\
        --output_dir OUT/motion_control --condition psi_image

MotionCtrl's recipe (Wang et al. 2024): the video model from train_video.py stays frozen (`--trainable omcm`) and
only the OMCM learns; training timesteps are drawn from [threshold, 1000) with probability 0.8 and from
[0, threshold) otherwise (`--high_timestep_threshold`, `--high_timestep_probability`), because the pipeline
applies the OMCM features only at t >= the U-Net's `motion_control_timestep_threshold` (700). The OMCM starts with
zero-initialised 1x1 output convolutions, so training starts from the uncontrolled model (G = 1 exactly).
`--condition sketch` trains the same adapter on the streamline sketch instead (1 input channel): the
VidSketch-style baseline of Table 7.1, with the same recipe and budget.

Options measured by a calibration run (tiny data, one core): v-prediction (`--prediction_type v_prediction`
with `--trainable all`: the ψ-dependent part of the ε loss is scaled by ᾱ/(1−ᾱ) at t >= 700, 0.023 at t = 750);
clips with motion (`--sample_stride 4`); an adapter learning rate above the U-Net's (`--adapter_lr_multiplier`);
`--motion_control_mid_block` (also add the last OMCM feature to the mid block: departs from MotionCtrl). During
training the features are applied at every sampled timestep unless `--training_gate_threshold` says otherwise.

Validation: the motion-control gain G (`motion_control_gain.py`: own / another clip's condition, t in
{750, 850, 950}, fixed noise, `--gain_seeds`, `--gain_windows`), the fixed-noise loss, and with
`--validation_videos N > 0` generated videos (mp4 in OUTPUT/validation/step-N/) scored by their optical-flow
cosine against ψ, beside `motion_scale=0` and shuffled-ψ controls (`video_validation.py`). final/ is a
`MotionControlVideoPipeline` folder; the condition is recorded in the OMCM's config.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from diffusers.training_utils import EMAModel

from smoke_video.models.motion_control_adapter import CONDITIONS
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import parse_with_config, script_parser
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.motion_control_gain import GAIN_SEEDS, GAIN_TIMESTEPS, motion_control_gain, prepare_gain_windows
from smoke_video.train.objectives import sample_motion_control_timesteps, video_loss
from smoke_video.train.runtime import (
    freeze,
    make_accelerator,
    make_dataloader,
    make_lr_scheduler,
    make_optimizer,
    optimizer_step,
)
from smoke_video.train.video_setup import (
    add_video_data_args,
    add_video_model_args,
    apply_video_model_args,
    check_video_data_args,
    check_video_model_args,
    new_omcm,
    sampling_guidance,
    video_datasets,
    video_prediction_type,
    video_schedulers,
    video_step_inputs,
    video_training_record,
    wrap_physics_guide,
)
from smoke_video.train.video_validation import generate_validation_videos, validation_clips, validation_loss


TRAINABLE = ("omcm", "omcm_and_motion", "all")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser, group = script_parser("Train the OMCM of the video model (MotionCtrl's recipe).", "motion control")
    group.add_argument("--video_pipeline", type=str, default=None, help="MotionControlVideoPipeline folder.")
    group.add_argument("--condition", type=str, default="psi_image", choices=sorted(CONDITIONS))
    group.add_argument("--trainable", type=str, default="omcm", choices=TRAINABLE, help="[omcm: base frozen]")
    group.add_argument(
        "--omcm_init",
        type=str,
        default="zero",
        choices=["zero", "pipeline"],
        help="zero: a new OMCM with zero output convs; pipeline: continue from the folder's OMCM.",
    )
    group.add_argument("--adapter_lr_multiplier", type=float, default=1.0, help="OMCM lr = this x --learning_rate.")
    group.add_argument(
        "--motion_control_mid_block",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="Also add the last OMCM feature to the mid block (departs from MotionCtrl) [the pipeline's setting].",
    )
    group.add_argument(
        "--prediction_type", type=str, default=None, choices=["epsilon", "v_prediction"], help="[the pipeline's]"
    )
    group.add_argument("--high_timestep_threshold", type=int, default=None, help="[the U-Net's threshold, 700]")
    group.add_argument("--high_timestep_probability", type=float, default=0.8, help="MotionCtrl: 0.8")
    group.add_argument(
        "--training_gate_threshold",
        type=int,
        default=0,
        help="Apply the OMCM features in training only at t >= this (0: at every t; inference uses the U-Net's).",
    )
    group.add_argument(
        "--motion_control_timestep_threshold",
        type=int,
        default=None,
        help="Set the saved U-Net's inference gate: features at t >= this (0: every step) [the U-Net's, 700].",
    )
    gain = parser.add_argument_group("motion-control gain G")
    gain.add_argument("--gain_windows", type=int, default=48, help="Val windows in G (fewer on tiny data).")
    gain.add_argument("--gain_seeds", type=int, nargs="+", default=list(GAIN_SEEDS), help="Noise seeds of G.")
    gain.add_argument("--gain_timesteps", type=int, nargs="+", default=list(GAIN_TIMESTEPS))
    add_video_data_args(parser)
    add_video_model_args(parser)
    parser.set_defaults(
        train_batch_size=4, learning_rate=3e-4, max_train_steps=2000, checkpointing_steps=500, validation_steps=500
    )
    args = parse_with_config(parser, argv, required=("data", "output_dir", "video_pipeline"))
    check_video_data_args(args)
    if not args.adapter_lr_multiplier > 0:
        raise ValueError(f"--adapter_lr_multiplier: expected > 0, got {args.adapter_lr_multiplier}")
    if not 0.0 <= args.high_timestep_probability <= 1.0:
        raise ValueError(f"--high_timestep_probability: expected [0, 1], got {args.high_timestep_probability}")
    if args.gain_windows < 2:
        raise ValueError(f"--gain_windows: expected >= 2, got {args.gain_windows}")
    check_video_model_args(args)
    if args.min_timestep is not None:
        raise ValueError(
            "--min_timestep: train_motion_control draws its timesteps with --high_timestep_probability; "
            f"--min_timestep is train_video's, got {args.min_timestep}"
        )
    if args.motion_control_timestep_threshold is not None and not 0 <= args.motion_control_timestep_threshold < 1000:
        raise ValueError(
            f"--motion_control_timestep_threshold: expected [0, 1000), got {args.motion_control_timestep_threshold}"
        )
    return args


def load_video_pipeline(path: str) -> MotionControlVideoPipeline:
    """The stage pipeline written by train_video.py (or a previous train_motion_control.py run)."""
    if not (Path(path) / "model_index.json").is_file():
        raise ValueError(
            f"--video_pipeline: expected a MotionControlVideoPipeline folder (model_index.json), got {path!r}"
        )
    return MotionControlVideoPipeline.from_pretrained(path, local_files_only=True)


def select_trainable(unet, mode: str) -> None:
    """`--trainable`: the OMCM alone (base frozen, MotionCtrl), + the motion modules, or + the whole U-Net."""
    unet.requires_grad_(mode == "all")
    if mode == "omcm_and_motion":
        unet.freeze_unet2d_params()  # upstream: everything frozen but the motion modules


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    start = time.perf_counter()

    # 1. The video model (frozen VAE, text encoder; the U-Net as --trainable says) and the OMCM
    source = load_video_pipeline(args.video_pipeline)
    vae, text_encoder, tokenizer, unet = source.vae, source.text_encoder, source.tokenizer, source.unet
    freeze((vae, text_encoder), accelerator.device)
    prediction_type = video_prediction_type(
        args.prediction_type,
        source.scheduler.config.prediction_type,
        args.trainable != "all",
        "the video model's",
        "--trainable all",
    )
    if args.omcm_init == "pipeline":
        adapter = source.motion_control_adapter
        if adapter.config.condition != args.condition:
            raise ValueError(
                f"--omcm_init pipeline: expected the folder's OMCM to take --condition {args.condition!r}, "
                f"got one for {adapter.config.condition!r}"
            )
    else:
        adapter = new_omcm(source.motion_control_adapter.config, unet, vae, args.condition, args.seed)
    if args.motion_control_mid_block is not None:
        unet.register_to_config(motion_control_mid_block=args.motion_control_mid_block)
    threshold = unet.config.motion_control_timestep_threshold
    high_threshold = threshold if args.high_timestep_threshold is None else args.high_timestep_threshold
    if args.motion_control_timestep_threshold is not None:
        unet.register_to_config(motion_control_timestep_threshold=args.motion_control_timestep_threshold)
    select_trainable(unet, args.trainable)
    adapter.requires_grad_(True)
    if args.gradient_checkpointing:
        unet.enable_gradient_checkpointing()
    unet.to(accelerator.device)
    unet_trains = any(p.requires_grad for p in unet.parameters())
    unet.train(unet_trains)
    adapter.train()
    noise_scheduler, inference_scheduler = video_schedulers(source.scheduler.config, prediction_type)
    num_train_timesteps = noise_scheduler.config.num_train_timesteps
    if not 0 < high_threshold < num_train_timesteps:
        raise ValueError(f"--high_timestep_threshold: expected in (0, {num_train_timesteps}), got {high_threshold}")

    # 2. Data, the validation windows of G and the loss, the validation clips
    train_dataset, val_windows_dataset, val_clips_dataset = video_datasets(args, unet.config.motion_max_seq_length)
    guide = apply_video_model_args(unet, args, train_dataset)
    train_dataloader = make_dataloader(wrap_physics_guide(train_dataset, guide, args.output_dir), args)
    with torch.no_grad():
        gain_windows = prepare_gain_windows(
            val_windows_dataset, vae, tokenizer, text_encoder, args.condition, args.gain_windows, **guide
        )
        loss_windows = prepare_gain_windows(
            val_windows_dataset, vae, tokenizer, text_encoder, args.condition, args.num_validation_windows, **guide
        )
    clips = validation_clips(val_clips_dataset, args.validation_videos) if args.validation_videos else []

    # 3. EMA, optimizer (the OMCM at --adapter_lr_multiplier x lr), schedule, hooks
    adapter_params = list(adapter.parameters())
    unet_params = [p for p in unet.parameters() if p.requires_grad]
    params = adapter_params + unet_params
    groups = [{"params": adapter_params, "lr": args.learning_rate * args.adapter_lr_multiplier}]
    if unet_params:
        groups.append({"params": unet_params, "lr": args.learning_rate})
    ema = EMAModel(params, decay=args.ema_decay) if args.use_ema else None
    if ema is not None:
        accelerator.register_for_checkpointing(ema)
    models = {"motion_control_adapter": ckpt.CheckpointedModel(adapter)}
    if unet_trains:
        models["unet"] = ckpt.CheckpointedModel(unet)
    ckpt.register_checkpoint_hooks(accelerator, models)
    optimizer = make_optimizer(groups, args)
    lr_scheduler = make_lr_scheduler(optimizer, args, accelerator)
    if unet_trains:
        adapter, unet, optimizer, train_dataloader, lr_scheduler = accelerator.prepare(
            adapter, unet, optimizer, train_dataloader, lr_scheduler
        )
    else:
        adapter, optimizer, train_dataloader, lr_scheduler = accelerator.prepare(
            adapter, optimizer, train_dataloader, lr_scheduler
        )
    trained = (adapter, unet) if unet_trains else (adapter,)
    unwrapped_adapter, unwrapped_unet = accelerator.unwrap_model(adapter), accelerator.unwrap_model(unet)

    # 4. Resume, logs, the stage pipeline for validation
    run = Bookkeeping(accelerator, args, "train_motion_control.py", start)
    guidance = sampling_guidance(args, source.config.sampling_guidance_scale)
    pipe = MotionControlVideoPipeline(
        vae, text_encoder, tokenizer, unwrapped_unet, unwrapped_adapter, inference_scheduler, guidance
    )
    pipe.set_progress_bar_config(disable=True)

    def evaluate(step: int) -> tuple[dict, dict]:
        """G, the fixed-noise loss and the scored videos."""
        try:
            metrics = motion_control_gain(
                unwrapped_unet, unwrapped_adapter, noise_scheduler, gain_windows, args.gain_timesteps, args.gain_seeds
            )
            metrics.update(
                validation_loss(unwrapped_unet, unwrapped_adapter, noise_scheduler, loss_windows, seed=args.seed)
            )
            if clips:
                unwrapped_unet.eval()
                unwrapped_adapter.eval()
                metrics.update(
                    generate_validation_videos(
                        pipe,
                        clips,
                        args.condition,
                        args.output_dir,
                        step,
                        controls=True,
                        num_inference_steps=args.validation_inference_steps,
                        guidance_scale=args.validation_guidance_scale,
                        seed=args.seed,
                    )
                )
        finally:
            unwrapped_unet.train(unet_trains)
            unwrapped_adapter.train()
        return metrics, {}

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(step, lambda: evaluate(step), [(ema, params)])

    # 5. Train
    for batch in run.batches(train_dataloader):
        with accelerator.accumulate(*trained):
            inputs, noise = video_step_inputs(batch, args, vae, tokenizer, text_encoder, unet, guide, args.condition)
            timesteps = sample_motion_control_timesteps(
                inputs.latents.shape[0],
                None,  # the global RNG: restored on resume
                num_train_timesteps if args.max_timestep is None else args.max_timestep,
                high_threshold,
                args.high_timestep_probability,
                device=inputs.latents.device,
            )
            features = adapter(inputs.conditions)  # each (B * F, C_i, h_i, w_i)
            loss = video_loss(
                unet,
                noise_scheduler,
                inputs.latents,
                inputs.prompt_embeds,
                timesteps,
                noise=noise,
                first_frame_latents=inputs.first_frame_latents,
                motion_control_features=features,
                motion_control_timestep_threshold=args.training_gate_threshold,
                motion_loss_weight=args.motion_loss_weight,
            )
            optimizer_step(accelerator, loss, params, optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, params)])
    run.close()

    # 6. Final: EMA weights, a last validation, the MotionControlVideoPipeline folder (written last)
    run.finish(
        pipe.save_pretrained,
        validate,
        [(ema, params)],
        trained_parameters={
            "omcm": sum(p.numel() for p in adapter_params),
            "unet": sum(p.numel() for p in unet_params),
        },
        condition=args.condition,
        prediction_type=prediction_type,
        motion_control_mid_block=bool(unwrapped_unet.config.motion_control_mid_block),
        **video_training_record(unwrapped_unet, guide, args),
    )


if __name__ == "__main__":
    main(parse_args())
