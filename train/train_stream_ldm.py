"""Train the sketch -> ψ latent diffusion U-Net (the stream stage, `SketchToStreamPipeline`).

    accelerate launch train/train_stream_ldm.py --vae OUT/psi_vae/final --cond_vae OUT/sketch_vae/final \
        --data DATA --output_dir OUT/stream_ldm

The setup both sketch stages share (frozen autoencoders, latents, U-Net, final/) is `sketch_ldm_stage`.
`--condition_dropout p` trains on the blank sketch's latent instead of the sketch's with probability p, so that
the saved pipeline can sample with sketch guidance (guidance_scale > 1: follow the strokes more closely than the
plain conditional sample); `--sampling_guidance_scale` records its default. Validation samples the stage pipeline
on validation sketches: ψ Pearson and whole-field velocity cosine against the true ψ (and "another clip's ψ"
baseline).
"""

from __future__ import annotations

import argparse
import time

import torch
from diffusers import AutoencoderKL, DDPMScheduler

from smoke_video.eval.psi_agreement import pearson, velocity_cosine
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.latents import encode_sketch_condition
from smoke_video.train import checkpointing as ckpt
from smoke_video.train import sketch_ldm_stage as stage
from smoke_video.train.args import parse_with_config
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import conditional_ldm_loss
from smoke_video.train.runtime import make_accelerator, make_dataloader, optimizer_step, prepare_training
from smoke_video.train.sketch_ldm_data import SketchPairs, cache_latents, training_latents, validation_samples


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Train the sketch -> ψ latent diffusion U-Net.")
    group = stage.add_sketch_ldm_args(parser)
    stage.add_dropout_arg(group, "--condition_dropout", 0.0, "the blank sketch", "sketch guidance")
    parser.set_defaults(task="stream")
    args = parse_with_config(parser, argv, required=("data", "output_dir", "vae", "cond_vae"))
    stage.resolve_sampling_args(args)
    stage.check_dropout(args.condition_dropout, "--condition_dropout")
    for name in ("sampling_guidance_scale", "validation_guidance_scale"):
        value = getattr(args, name)
        if value > 1.0 and args.condition_dropout <= 0.0:
            raise ValueError(
                f"--{name}: expected --condition_dropout > 0 for sketch guidance > 1 (the U-Net must also learn "
                f"the blank sketch), got {value} with --condition_dropout {args.condition_dropout}"
            )
    return args


@torch.no_grad()
def blank_condition_latent(cond_vae: AutoencoderKL, height: int, width: int, device: torch.device) -> torch.Tensor:
    """(1, Cc, h, w): the condition latent of the blank sketch, encoded as the pipeline encodes a sketch."""
    return encode_sketch_condition(cond_vae, torch.zeros(1, 1, height, width), device)  # no strokes


@torch.no_grad()
def log_validation(pipe, samples: dict, args: argparse.Namespace) -> tuple[dict, dict]:
    """Sample the stage on the validation sketches; ψ Pearson and velocity cosine against the true ψ, a few images."""
    cond, truth = samples["sketch"], samples["psi"]
    with stage.eval_mode(pipe.unet):
        psi = stage.sample_validation(pipe, cond, args).psi.float()
    fields, true_fields = psi[:, 0].double().cpu().numpy(), truth[:, 0].double().numpy()  # (B, H, W)
    values = {
        "psi_pearson": float(pearson(fields, true_fields).mean()),
        "velocity_cosine": float(velocity_cosine(fields, true_fields).mean()),
    }
    if samples["other_clip"] is not None:  # another scene's ψ: what a model that ignores the sketch could reach
        other = true_fields[samples["other_clip"].numpy()]
        values["psi_pearson_other_clip"] = float(pearson(other, true_fields).mean())
        values["velocity_cosine_other_clip"] = float(velocity_cosine(other, true_fields).mean())
    scale = truth.flatten(1).abs().amax(1).clamp_min(1e-12).view(-1, 1, 1, 1)
    shown = [unit_rgb(truth / scale), unit_rgb(psi / scale)]  # ψ, ψ̂ on ψ's scale
    return values, stage.validation_images(cond, shown, args.num_validation_images)


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    start = time.perf_counter()

    # 1. Frozen autoencoders, data (cached latents by default), the U-Net
    vae, cond_vae = stage.load_autoencoders(args, accelerator.device)
    pairs = SketchPairs(args.data, args.task, "train", vae, seed=args.seed)
    train_dataset = cache_latents(pairs, vae, cond_vae, accelerator.device) if args.cache_latents else pairs
    val_samples = validation_samples(args.data, args.task, args.num_validation_samples)
    height, width = pairs.samples.config.height, pairs.samples.config.width
    blank = blank_condition_latent(cond_vae, height, width, accelerator.device)  # the dropped sketch
    train_dataloader = make_dataloader(train_dataset, args)
    unet, init = stage.build_unet(args, vae, cond_vae, height)
    del init
    unet.train()
    noise_scheduler = DDPMScheduler.from_config(stage.inference_scheduler(args).config)  # same betas and target

    # 2. EMA, optimizer, schedule, hooks
    ema = stage.unet_ema(unet, args)
    ckpt.register_checkpoint_hooks(accelerator, {"unet": ckpt.CheckpointedModel(unet, ema=ema)})
    parameters = list(unet.parameters())
    unet, optimizer, train_dataloader, lr_scheduler = prepare_training(
        accelerator, unet, parameters, train_dataloader, args, ema
    )

    # 3. Resume, logs, the stage pipeline that validates and is saved
    run = Bookkeeping(accelerator, args, "train_stream_ldm.py", start)
    unwrapped = accelerator.unwrap_model(unet)
    pipe = stage.build_pipeline(args, vae, cond_vae, unwrapped)

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(step, lambda: log_validation(pipe, val_samples, args), [(ema, unwrapped.parameters())])

    # 4. Train
    for batch in run.batches(train_dataloader):
        with accelerator.accumulate(unet):
            latents, cond_latents, _, _ = training_latents(batch, vae, cond_vae, args.cache_latents)
            cond_latents = stage.drop_rows(cond_latents, blank, args.condition_dropout)  # the blank sketch's
            loss = conditional_ldm_loss(unet, noise_scheduler, latents, cond_latents)
            optimizer_step(accelerator, loss, parameters, optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, unet.parameters())])
    run.close()

    # 5. Final: EMA weights, a last validation, the stage pipeline's folder (written last)
    run.finish(pipe.save_pretrained, validate, [(ema, unwrapped.parameters())], task=args.task)


if __name__ == "__main__":
    main(parse_args())
