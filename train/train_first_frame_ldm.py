"""Train the masked sketch + prompt -> first frame latent diffusion U-Net (`SketchToFirstFramePipeline`).

    accelerate launch train/train_first_frame_ldm.py --vae OUT/frame_vae/final --cond_vae OUT/masked_vae/final \
        --data DATA --output_dir OUT/first_frame_ldm

The setup both sketch stages share (frozen autoencoders, latents, U-Net, final/) is `sketch_ldm_stage`. Each
sample's prompt enters through the stage's own small CLIP text encoder (`frame_text_encoder` of the preset,
random): its projected pooled embedding is added to the U-Net's time embedding (`pipeline_sketch_to_first_frame`).
It trains jointly with the U-Net unless `--freeze_text_encoder`, and `--prompt_dropout` (default 0.1) replaces
prompts by the empty one so that classifier-free guidance works. `--prediction_type v_prediction` learns the
prompt faster: what it decides (colour, background) is fixed at high t, where the ε loss hardly weighs the clean
frame (its weight ᾱ/(1-ᾱ); tests/train/test_first_frame_follows_the_prompt.py).
`--recolour_copies K` adds K recoloured versions of every training pair (`sim.recolour`: the same smoke in other
named colours over other named backgrounds, composited as the renderer does, the prompt's colour and background
words rewritten), so that every colour x background pair of the prompt vocabulary is trained on, not only the ones
the scenes drew; they are encoded with the rest when latents are cached. Validation stays on real pairs: PSNR
against the true first frame (and against another clip's frame); the mean-colour error |mean RGB(sample) - mean
RGB(truth)| with the sample's own prompt and, as the prompt-following check, with another clip's prompt (same
sketch, same noise).
"""

from __future__ import annotations

import argparse
import time

import torch
from diffusers import DDPMScheduler
from diffusers.training_utils import EMAModel

from smoke_video.image_range import from_signed
from smoke_video.pipelines.components import build_first_frame_text_encoder
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import check_num_inference_steps
from smoke_video.pipelines.pipeline_sketch_to_first_frame import pooled_prompt_embeds, tokenize_prompts
from smoke_video.train import checkpointing as ckpt
from smoke_video.train import metrics
from smoke_video.train import sketch_ldm_stage as stage
from smoke_video.train.args import parse_with_config
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import check_smoke_weight, conditional_ldm_loss, smoke_pixel_weights
from smoke_video.train.runtime import make_accelerator, make_dataloader, optimizer_step, prepare_training
from smoke_video.train.sketch_ldm_data import (
    PixelWeights,
    SketchPairs,
    cache_latents,
    training_latents,
    validation_samples,
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Train the masked sketch + prompt -> first frame LDM U-Net.")
    group = stage.add_sketch_ldm_args(parser)
    stage.add_dropout_arg(group, "--prompt_dropout", 0.1, "the empty prompt", "classifier-free guidance")
    group.add_argument(
        "--freeze_text_encoder",
        action="store_true",
        help="Keep the stage's (random) text encoder fixed instead of training it with the U-Net.",
    )
    group.add_argument(
        "--recolour_copies",
        type=int,
        default=0,
        help="Add this many recoloured versions of every training pair (sim/recolour.py: other named smoke colours "
        "and backgrounds, the prompt rewritten to match) [0: the pairs as stored]. A new --seed draws new looks.",
    )
    group.add_argument(
        "--sampling_num_inference_steps",
        type=int,
        default=None,
        help="The denoising steps the saved pipeline samples with by default (recorded as its "
        "`sampling_num_inference_steps`) [none recorded: the pipeline's 50].",
    )
    group.add_argument(
        "--smoke_weight",
        type=float,
        default=0.0,
        help="Weight each latent's loss by 1 + this x the RGB distance of its pixels from the frame's background "
        "(train_autoencoder's rule, averaged over the pixels a latent covers): the smoke, a few %% of the frame, "
        "then counts [0: plain MSE].",
    )
    group.add_argument(
        "--smoke_weight_full_at",
        type=float,
        default=None,
        help="The RGB distance at which a pixel gets the whole --smoke_weight (thin smoke weighs as much as thick) "
        "[none: in proportion to the distance].",
    )
    parser.set_defaults(task="first_frame")
    args = parse_with_config(parser, argv, required=("data", "output_dir", "vae", "cond_vae"))
    check_num_inference_steps(args.sampling_num_inference_steps, "--sampling_num_inference_steps")
    stage.resolve_sampling_args(args, args.sampling_num_inference_steps)
    if args.recolour_copies < 0:
        raise ValueError(f"--recolour_copies: expected >= 0, got {args.recolour_copies}")
    if args.smoke_weight < 0.0:
        raise ValueError(f"--smoke_weight: expected >= 0, got {args.smoke_weight}")
    check_smoke_weight(args.smoke_weight, args.smoke_weight_full_at)
    stage.check_dropout(args.prompt_dropout, "--prompt_dropout")
    return args


def loss_weight_fn(args: argparse.Namespace) -> PixelWeights | None:
    """`--smoke_weight`: the first frame's per-pixel loss weights (`objectives.smoke_pixel_weights`), else None."""
    if args.smoke_weight <= 0.0:
        return None
    return lambda target: smoke_pixel_weights(target, args.smoke_weight, args.smoke_weight_full_at)


def mean_colour_error(images: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Per sample, the L2 distance of the two images' mean RGB (both (B, 3, H, W) in [0, 1]): (B,)."""
    return (images.float().mean(dim=(2, 3)) - truth.float().mean(dim=(2, 3))).norm(dim=1)


@torch.no_grad()
def log_validation(pipe, samples: dict, args: argparse.Namespace) -> tuple[dict, dict]:
    """Sample the stage on the validation masked sketches and prompts; PSNR and mean-colour error against the true
    first frame (also with another clip's prompt: the prompt-following check), a few images."""
    cond, truth = samples["masked_sketch"], samples["first_frame"]
    other_clip = samples["other_clip"]
    with stage.eval_mode(pipe.unet, pipe.text_encoder):
        frames = stage.sample_validation(pipe, cond, args, prompt=samples["prompt"]).images.float().cpu()
        swapped = None  # the same sketches and noise with another clip's prompt
        if other_clip is not None:
            prompts = [samples["prompt"][int(j)] for j in other_clip]
            swapped = stage.sample_validation(pipe, cond, args, prompt=prompts).images.float().cpu()
    true = from_signed(truth)
    values = {"psnr": float(metrics.psnr(frames, true).mean())}
    values["mean_colour_error"] = float(mean_colour_error(frames, true).mean())
    if other_clip is not None:  # another scene's frame: what a model that ignores the condition could reach
        other = from_signed(truth[other_clip])
        values["psnr_other_clip"] = float(metrics.psnr(other, true).mean())
        values["mean_colour_error_other_clip"] = float(mean_colour_error(other, true).mean())
    if swapped is not None:
        values["mean_colour_error_other_prompt"] = float(mean_colour_error(swapped, true).mean())
    shown = [true, frames] + ([] if swapped is None else [swapped])
    return values, stage.validation_images(cond, shown, args.num_validation_images)


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    start = time.perf_counter()

    # 1. Frozen autoencoders, the stage's text encoder, data (cached latents by default), the U-Net
    vae, cond_vae = stage.load_autoencoders(args, accelerator.device)
    text_encoder, tokenizer = build_first_frame_text_encoder(args.model_preset, args.seed)
    train_text = not args.freeze_text_encoder
    text_encoder.requires_grad_(train_text)
    text_encoder.train(train_text)
    text_encoder.to(accelerator.device)
    empty_ids = tokenize_prompts(tokenizer, [""])  # (1, L): what a dropped prompt becomes
    pairs = SketchPairs(args.data, args.task, "train", vae, tokenizer, args.recolour_copies, args.seed)
    pixel_weights = loss_weight_fn(args)
    train_dataset = (
        cache_latents(pairs, vae, cond_vae, accelerator.device, pixel_weights) if args.cache_latents else pairs
    )
    val_samples = validation_samples(args.data, args.task, args.num_validation_samples)
    train_dataloader = make_dataloader(train_dataset, args)
    unet, init = stage.build_unet(args, vae, cond_vae, pairs.samples.config.height)
    if init is not None:
        text_encoder.load_state_dict(init.text_encoder.state_dict())
        del init
    unet.train()
    noise_scheduler = DDPMScheduler.from_config(stage.inference_scheduler(args).config)  # same betas and target

    # 2. EMA, optimizer, schedule, hooks
    ema = stage.unet_ema(unet, args)
    # A trained text encoder gets its own EMA (a transformers model: no `from_config` for EMAModel.save_pretrained,
    # so accelerate checkpoints its state as a custom object); final/ gets both averages.
    text_ema = EMAModel(text_encoder.parameters(), decay=args.ema_decay) if args.use_ema and train_text else None
    if text_ema is not None:
        accelerator.register_for_checkpointing(text_ema)
    checkpointed = {"unet": ckpt.CheckpointedModel(unet, ema=ema)}
    parameters = list(unet.parameters())
    if train_text:
        checkpointed["text_encoder"] = ckpt.CheckpointedModel(text_encoder)
        parameters += list(text_encoder.parameters())
    ckpt.register_checkpoint_hooks(accelerator, checkpointed)
    unet, optimizer, train_dataloader, lr_scheduler = prepare_training(
        accelerator, unet, parameters, train_dataloader, args, ema
    )
    trained_models = [unet]
    if train_text:
        text_encoder = accelerator.prepare(text_encoder)
        trained_models.append(text_encoder)
    if text_ema is not None:
        text_ema.to(accelerator.device)

    # 3. Resume, logs, the stage pipeline that validates and is saved
    run = Bookkeeping(accelerator, args, "train_first_frame_ldm.py", start)
    unwrapped = accelerator.unwrap_model(unet)
    unwrapped_text = accelerator.unwrap_model(text_encoder)
    text_parameters = list(unwrapped_text.parameters()) if text_ema is not None else []
    pipe = stage.build_pipeline(args, vae, cond_vae, unwrapped, text_encoder=unwrapped_text, tokenizer=tokenizer)

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(
            step,
            lambda: log_validation(pipe, val_samples, args),
            [(ema, unwrapped.parameters()), (text_ema, text_parameters)],
        )

    # 4. Train
    for batch in run.batches(train_dataloader):
        with accelerator.accumulate(*trained_models):
            latents, cond_latents, weights, extra = training_latents(
                batch, vae, cond_vae, args.cache_latents, pixel_weights
            )
            input_ids = stage.drop_rows(extra[0], empty_ids, args.prompt_dropout)  # the (possibly dropped) prompt
            with torch.set_grad_enabled(train_text):
                class_labels = pooled_prompt_embeds(text_encoder, input_ids)
            loss = conditional_ldm_loss(
                unet, noise_scheduler, latents, cond_latents, class_labels=class_labels, weights=weights
            )
            optimizer_step(accelerator, loss, parameters, optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(
                lr_scheduler.get_last_lr()[0], validate, [(ema, unet.parameters()), (text_ema, text_parameters)]
            )
    run.close()

    # 5. Final: EMA weights, a last validation, the stage pipeline's folder (written last)
    averages = [(ema, unwrapped.parameters()), (text_ema, text_parameters)]
    run.finish(pipe.save_pretrained, validate, averages, task=args.task)


if __name__ == "__main__":
    main(parse_args())
