"""Train a style LoRA (Hu et al. 2022) from a handful of style images, for the optional first-frame style step.

    accelerate launch train/train_style_lora.py --pipeline SD_FOLDER --images STYLE_DIR --trigger sks \
        --output_dir OUT/style_lora

Dissertation Sec. 6.2 (Fig. 6.5-6.7): a few stylised smoke images teach a LoRA on the U-Net's attention
projections (to_q, to_k, to_v, to_out.0) of an SD-layout text-to-image model (`--pipeline`: any folder that
`StableDiffusionImg2ImgPipeline.from_pretrained` loads — SD1.5, or train_image_unet.py's final/); the base
U-Net, text encoder and autoencoder stay frozen. Each image's caption is its `NAME.txt` beside it, else
`--caption`; `{trigger}` in either is replaced by `--trigger` (the prompt of `LoRAStyleStep` starts with it).
As diffusers' `examples/text_to_image/train_text_to_image_lora.py`, the objective is the DDPM loss on the
images' latents. Validation: the denoising loss of the style images at t = 500 with fixed noise, and img2img of
`--validation_image` with the LoRA on and off ("lora_effect": their mean absolute difference). final/ = the LoRA
saved with `save_lora_weights` (pytorch_lora_weights.safetensors), for `LoRAStyleStep.from_lora(pipe, final)`.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import numpy as np
import PIL.Image
import torch
from accelerate.utils import set_seed
from diffusers import DDPMScheduler, StableDiffusionImg2ImgPipeline
from diffusers.training_utils import EMAModel
from diffusers.utils import convert_state_dict_to_diffusers, convert_unet_state_dict_to_peft
from peft import LoraConfig, get_peft_model_state_dict, set_peft_model_state_dict
from torch.utils.data import TensorDataset

from smoke_video.image_range import from_signed
from smoke_video.pipelines.latents import scale_latents
from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import add_common_args, parse_with_config
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import denoising_loss, prediction_target, sample_timesteps
from smoke_video.train.runtime import (
    make_accelerator,
    make_dataloader,
    make_lr_scheduler,
    make_optimizer,
    optimizer_step,
    trainable_parameters,
)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp")
LORA_TARGETS = ["to_k", "to_q", "to_v", "to_out.0"]
VALIDATION_TIMESTEP = 500


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Train a style LoRA on an SD-layout img2img-capable pipeline.")
    add_common_args(parser)
    group = parser.add_argument_group("style LoRA")
    group.add_argument("--pipeline", type=str, default=None, help="SD-layout folder (unet/, vae/, text_encoder/...).")
    group.add_argument(
        "--images", type=str, default=None, help="Folder of style images (+ optional NAME.txt captions)."
    )
    group.add_argument("--trigger", type=str, default=None, help="The LoRA's trigger word (start of its prompts).")
    group.add_argument("--caption", type=str, default="{trigger} style smoke", help="Caption of images without .txt.")
    group.add_argument("--rank", type=int, default=4, help="LoRA rank (lora_alpha = rank).")
    group.add_argument(
        "--resolution", type=int, default=None, help="Training size [the U-Net's sample size x VAE factor]."
    )
    group.add_argument("--random_flip", action="store_true", help="Flip images horizontally at random.")
    group.add_argument(
        "--validation_image", type=str, default=None, help="Image restyled at validation [first image]."
    )
    group.add_argument("--validation_strength", type=float, default=0.6)
    group.add_argument("--validation_inference_steps", type=int, default=20)
    parser.set_defaults(
        train_batch_size=1, learning_rate=1e-4, max_train_steps=500, checkpointing_steps=100, validation_steps=100
    )
    args = parse_with_config(parser, argv, required=("output_dir", "pipeline", "images", "trigger"))
    if args.rank < 1:
        raise ValueError(f"--rank: expected >= 1, got {args.rank}")
    return args


def style_images(folder: str, trigger: str, caption: str) -> tuple[list[PIL.Image.Image], list[str]]:
    """The images of `folder` (sorted by name) and their captions (NAME.txt or `caption`), trigger filled in."""
    paths = (
        sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if Path(folder).is_dir()
        else []
    )
    if not paths:
        raise ValueError(f"--images: expected a folder with {'/'.join(IMAGE_SUFFIXES)} images, got {folder!r}")
    captions = []
    for path in paths:
        text = path.with_suffix(".txt")
        captions.append((text.read_text().strip() if text.is_file() else caption).replace("{trigger}", trigger))
    return [PIL.Image.open(p).convert("RGB") for p in paths], captions


def to_tensor(image: PIL.Image.Image, size: int) -> torch.Tensor:
    """Centre-crop to a square, resize to `size`, (3, size, size) in [-1, 1]."""
    w, h = image.size
    side = min(w, h)
    image = image.crop(((w - side) // 2, (h - side) // 2, (w - side) // 2 + side, (h - side) // 2 + side))
    image = image.resize((size, size), PIL.Image.BICUBIC)
    return torch.from_numpy(np.asarray(image, dtype=np.float32) / 127.5 - 1.0).permute(2, 0, 1)


def save_lora(unet: torch.nn.Module, folder: str) -> None:
    """The U-Net's LoRA in diffusers' format (pytorch_lora_weights.safetensors)."""
    layers = convert_state_dict_to_diffusers(get_peft_model_state_dict(unet))
    StableDiffusionImg2ImgPipeline.save_lora_weights(folder, unet_lora_layers=layers, safe_serialization=True)


def load_lora(unet: torch.nn.Module, folder: str) -> None:
    """Load a `save_lora` folder into the U-Net's "default" adapter (diffusers' LoRA examples' load hook)."""
    state, _ = StableDiffusionImg2ImgPipeline.lora_state_dict(folder)
    unet_state = convert_unet_state_dict_to_peft(
        {k[len("unet.") :]: v for k, v in state.items() if k.startswith("unet.")}
    )
    incompatible = set_peft_model_state_dict(unet, unet_state, adapter_name="default")
    unexpected = getattr(incompatible, "unexpected_keys", None)
    if unexpected:
        raise ValueError(f"{folder}: expected LoRA weights of this U-Net, got unexpected keys {unexpected[:4]}")


@torch.no_grad()
def log_validation(pipe, val: dict, args: argparse.Namespace) -> tuple[dict, dict]:
    """Loss of the style images at t = 500 (fixed noise), and img2img of the validation image with / without LoRA."""
    unet = pipe.unet
    unet.eval()
    t = torch.full((val["latents"].shape[0],), VALIDATION_TIMESTEP, dtype=torch.long, device=val["latents"].device)
    noisy = val["scheduler"].add_noise(val["latents"], val["noise"], t)
    prediction = unet(noisy, t, encoder_hidden_states=val["embeds"]).sample
    target = prediction_target(val["scheduler"], val["latents"], val["noise"], t)
    values = {f"val_loss_t{VALIDATION_TIMESTEP}": float(denoising_loss(prediction, target))}

    def restyle() -> torch.Tensor:
        return pipe(
            prompt=val["prompt"],
            image=val["image"],
            strength=args.validation_strength,
            num_inference_steps=args.validation_inference_steps,
            guidance_scale=1.0,
            generator=torch.Generator().manual_seed(args.seed),
            output_type="pt",
        ).images.cpu()

    styled = restyle()
    unet.disable_adapters()
    plain = restyle()
    unet.enable_adapters()
    unet.train()
    values["lora_effect"] = float((styled - plain).abs().mean())
    images = {"restyled": torch.cat([val["image"][0].cpu(), plain[0], styled[0]], dim=-1)}  # input | base | LoRA
    return values, images


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    set_seed(args.seed)
    start = time.perf_counter()

    # 1. The frozen base pipeline, a LoRA on its U-Net
    pipe = StableDiffusionImg2ImgPipeline.from_pretrained(
        args.pipeline, safety_checker=None, requires_safety_checker=False, local_files_only=True
    )
    pipe.set_progress_bar_config(disable=True)
    vae, text_encoder, tokenizer, unet = pipe.vae, pipe.text_encoder, pipe.tokenizer, pipe.unet
    for model in (vae, text_encoder, unet):
        model.requires_grad_(False)
    vae.to(accelerator.device).eval()
    text_encoder.to(accelerator.device).eval()
    torch.manual_seed(args.seed)
    unet.add_adapter(
        LoraConfig(r=args.rank, lora_alpha=args.rank, init_lora_weights="gaussian", target_modules=LORA_TARGETS)
    )
    unet.train()
    noise_scheduler = DDPMScheduler.from_config(pipe.scheduler.config)

    # 2. Style images: latents (posterior moments) and caption embeddings, computed once
    factor = 2 ** (len(vae.config.block_out_channels) - 1)
    sample_size = unet.config.sample_size
    size = args.resolution or factor * (sample_size if isinstance(sample_size, int) else sample_size[0])
    images, captions = style_images(args.images, args.trigger, args.caption)
    pixels = torch.stack([to_tensor(im, size) for im in images]).to(accelerator.device)  # (N, 3, S, S)
    with torch.no_grad():
        posterior = vae.encode(pixels).latent_dist
        flipped = vae.encode(pixels.flip(-1)).latent_dist if args.random_flip else posterior
        ids = tokenizer(
            captions, padding="max_length", max_length=tokenizer.model_max_length, truncation=True, return_tensors="pt"
        )
        embeds = text_encoder(ids.input_ids.to(accelerator.device))[0]  # (N, L, D)
    index = torch.arange(len(images))
    train_dataset = TensorDataset(index)
    train_dataloader = make_dataloader(train_dataset, args)
    validation_image = PIL.Image.open(args.validation_image).convert("RGB") if args.validation_image else images[0]
    val = {
        "latents": scale_latents(vae, posterior.mode()),
        "embeds": embeds,
        "noise": torch.randn(posterior.mean.shape, generator=torch.Generator().manual_seed(args.seed)).to(
            accelerator.device
        ),
        "scheduler": noise_scheduler,
        "prompt": captions[0],
        "image": from_signed(to_tensor(validation_image, size)[None]).to(accelerator.device),
    }

    # 3. Optimizer over the LoRA only, EMA of it (registered with accelerate), hooks writing LoRA folders
    lora_parameters = trainable_parameters(unet)
    ema = EMAModel(lora_parameters, decay=args.ema_decay) if args.use_ema else None
    ckpt.register_checkpoint_hooks(
        accelerator, {"unet_lora": ckpt.CheckpointedModel(unet, save=save_lora, load=load_lora)}
    )
    optimizer = make_optimizer(lora_parameters, args)
    lr_scheduler = make_lr_scheduler(optimizer, args, accelerator)
    unet, optimizer, train_dataloader, lr_scheduler = accelerator.prepare(
        unet, optimizer, train_dataloader, lr_scheduler
    )
    if ema is not None:
        ema.to(accelerator.device)
        accelerator.register_for_checkpointing(ema)

    # 4. Resume
    run = Bookkeeping(accelerator, args, "train_style_lora.py", start, captions=captions)
    unwrapped = accelerator.unwrap_model(unet)
    pipe.unet = unwrapped

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(step, lambda: log_validation(pipe, val, args), [(ema, lora_params())])

    def lora_params() -> list[torch.nn.Parameter]:
        return trainable_parameters(unwrapped)

    # 5. Train
    for (batch_index,) in run.batches(train_dataloader):
        with accelerator.accumulate(unet):
            i = batch_index.to(posterior.mean.device)
            mean, std = posterior.mean[i], posterior.std[i]
            if args.random_flip:
                flip = (torch.rand(i.shape[0], device=mean.device) < 0.5).view(-1, 1, 1, 1)
                mean = torch.where(flip, flipped.mean[i], mean)
                std = torch.where(flip, flipped.std[i], std)
            latents = scale_latents(vae, mean + std * torch.randn_like(mean))
            noise = torch.randn_like(latents)
            timesteps = sample_timesteps(latents.shape[0], noise_scheduler).to(latents.device)
            noisy = noise_scheduler.add_noise(latents, noise, timesteps)
            prediction = unet(noisy, timesteps, encoder_hidden_states=embeds[i]).sample
            loss = denoising_loss(prediction, prediction_target(noise_scheduler, latents, noise, timesteps))
            optimizer_step(accelerator, loss, lora_parameters, optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, lora_params())])
    run.close()

    # 6. Final: EMA weights, a last validation, the LoRA folder (written last)
    run.finish(
        functools.partial(save_lora, unwrapped), validate, [(ema, lora_params())], captions=captions, resolution=size
    )


if __name__ == "__main__":
    main(parse_args())
