"""Train a style LoRA (Hu et al. 2022) from a handful of style images, for the optional first-frame style step.

    accelerate launch train/train_style_lora.py --pipeline SD_FOLDER --images STYLE_DIR --trigger sks \
        --output_dir OUT/style_lora
    accelerate launch train/train_style_lora.py --pipeline OUT/image_unet/final --procedural_style inkwash \
        --data DATA --output_dir OUT/style_inkwash

Dissertation Sec. 6.2 (Fig. 6.5-6.7): a few stylised smoke images teach a LoRA on the U-Net's attention
projections (to_q, to_k, to_v, to_out.0) of an SD-layout text-to-image model (`--pipeline`: any folder that
`StableDiffusionImg2ImgPipeline.from_pretrained` loads — SD1.5, or train_image_unet.py's final/); the base
U-Net, text encoder and autoencoder stay frozen. Each image's caption is its `NAME.txt` beside it, else
`--caption`; `{trigger}` in either is replaced by `--trigger` (the prompt of `LoRAStyleStep` starts with it).
As diffusers' `examples/text_to_image/train_text_to_image_lora.py`, the objective is the DDPM loss on the
images' latents. `--procedural_style NAME` (sim/procedural_style.py) instead of `--images`: the style's
`--num_style_images` styled train frames of `--data` (train/style_images.py, written to OUT/style_images), its
trigger and caption. Validation: the denoising loss of the style images at t = 500 with fixed noise, and img2img of
`--validation_image` with the LoRA on and off ("lora_effect": their mean absolute difference); with a procedural
style also the PSNR of `--num_validation_frames` val first frames restyled with and without the LoRA vs the
style's exact answer (eval/style_fidelity.py). final/ = the LoRA saved with `save_lora_weights`
(pytorch_lora_weights.safetensors), for `LoRAStyleStep.from_lora(pipe, final)`, and `style.json` (name, trigger,
prompt and the img2img settings it was validated with: what `--style` uses by default). `--pixel_decoder FOLDER`
(an autoencoder on the base's latent space, e.g. the style base's own decoder) decodes validation as the shipped
style base will; `--pixel_loss_weight W` adds W x the MSE between the styled image and the decoded x0 of the
prediction (BENCHMARKS.md "The LoRA trained through the style decoder"). `--smoke_matte LOW HIGH` records the
matte the style is held to (pipelines/style_matte.py) in style.json, and validation holds its frames to it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import PIL.Image
import torch
from diffusers import AutoencoderKL, DDPMScheduler, StableDiffusionImg2ImgPipeline
from diffusers.training_utils import EMAModel
from diffusers.utils import convert_unet_state_dict_to_peft
from peft import LoraConfig, get_peft_model_state_dict, set_peft_model_state_dict
from torch.utils.data import TensorDataset

from smoke_video.atomic import atomic_write_text
from smoke_video.eval.style_fidelity import shape_kept, style_scores
from smoke_video.image_range import from_signed
from smoke_video.pipelines.latents import scale_latents, unscale_latents
from smoke_video.pipelines.style import ONE_STEP_SPACING, one_step_timestep
from smoke_video.pipelines.style_decoding import latent_space_differences
from smoke_video.pipelines.style_matte import check_smoke_matte, hold_to_smoke
from smoke_video.sim.procedural_style import get_style
from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import parse_with_config, script_parser
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import denoising_loss, predicted_sample, prediction_target, sample_timesteps
from smoke_video.train.paired_style_objective import paired_noisy_latents
from smoke_video.train.runtime import (
    make_accelerator,
    make_dataloader,
    optimizer_step,
    prepare_training,
    trainable_parameters,
)
from smoke_video.train.style_images import SOURCES, spread_frames, write_style_images


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp")
CAPTION = "{trigger} style smoke"
LORA_TARGETS = ["to_k", "to_q", "to_v", "to_out.0"]
STYLE_FILE = "style.json"  # final/'s record of the style: name, trigger, prompt, img2img settings
VALIDATION_TIMESTEP = 500


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser, group = script_parser("Train a style LoRA on an SD-layout img2img-capable pipeline.", "style LoRA")
    group.add_argument("--pipeline", type=str, default=None, help="SD-layout folder (unet/, vae/, text_encoder/...).")
    group.add_argument(
        "--images", type=str, default=None, help="Folder of style images (+ optional NAME.txt captions)."
    )
    group.add_argument("--trigger", type=str, default=None, help="The LoRA's trigger word (start of its prompts).")
    group.add_argument(
        "--procedural_style", type=str, default=None, help="A sim/procedural_style.py look instead of --images."
    )
    group.add_argument("--num_style_images", type=int, default=12, help="With --procedural_style: train frames.")
    group.add_argument("--num_validation_frames", type=int, default=8, help="With --procedural_style: val frames.")
    group.add_argument("--style_name", type=str, default=None, help="The style's name [procedural style / trigger].")
    group.add_argument(
        "--paired",
        action="store_true",
        help="With --procedural_style: learn img2img from each image's unstyled source (train/paired_style_objective.py).",
    )
    group.add_argument(
        "--paired_max_timestep", type=int, default=None, help="Largest t of --paired [validation_strength x T]."
    )
    group.add_argument(
        "--paired_one_step",
        action="store_true",
        help="With --paired: train the one img2img step the style then runs - the source noised to the timestep "
        "where img2img starts at --validation_strength on a trailing schedule of --validation_inference_steps "
        "(whose product must lie in [1, 2): one step), the styled frame its target; style.json records "
        '"timestep_spacing": "trailing".',
    )
    group.add_argument(
        "--pixel_decoder",
        type=str,
        default=None,
        help="An autoencoder folder on the base's latent space (its encoder, quant_conv and scaling factor: the "
        "style base's own decoder, the recipe's `style_decoder`): validation decodes with it, and with "
        "--pixel_loss_weight the LoRA is trained through it [the base's vae].",
    )
    group.add_argument(
        "--pixel_loss_weight",
        type=float,
        default=0.0,
        help="Weight of the MSE between the styled image and the decoded x0 the LoRA predicts (pixels in [-1, 1]), "
        "added to the denoising loss: the LoRA learns what the decoder draws, not only the encoded target [0].",
    )
    group.add_argument(
        "--smoke_matte",
        type=float,
        nargs=2,
        default=None,
        metavar=("LOW", "HIGH"),
        help="style.json's `smoke_matte`: the styled frame held to the unstyled frame's smoke (pipelines/"
        "style_matte.py), also at validation (the val IoU and PSNR of the held frames) [none].",
    )
    group.add_argument("--lora_targets", type=str, nargs="+", default=LORA_TARGETS, help="Modules given a LoRA.")
    group.add_argument("--caption", type=str, default=CAPTION, help="Caption of images without .txt.")
    group.add_argument("--rank", type=int, default=4, help="LoRA rank (lora_alpha = rank).")
    group.add_argument(
        "--resolution", type=int, default=None, help="Training size [the U-Net's sample size x VAE factor]."
    )
    group.add_argument("--random_flip", action="store_true", help="Flip images horizontally at random.")
    group.add_argument(
        "--validation_image", type=str, default=None, help="Image restyled at validation [first image]."
    )
    group.add_argument("--validation_strength", type=float, default=0.6, help="(style.json's strength)")
    group.add_argument("--validation_inference_steps", type=int, default=20)
    group.add_argument("--validation_guidance_scale", type=float, default=1.0)
    parser.set_defaults(
        train_batch_size=1, learning_rate=1e-4, max_train_steps=500, checkpointing_steps=100, validation_steps=100
    )
    args = parse_with_config(parser, argv, required=("output_dir", "pipeline"))
    if args.procedural_style is not None:
        style = get_style(args.procedural_style)
        if args.data is None or args.images is not None:
            raise ValueError(
                "--procedural_style: expected --data (the renders it styles) and no --images, got "
                f"--data {args.data!r}, --images {args.images!r}"
            )
        args.trigger = args.trigger or style.trigger
        args.caption = style.caption if args.caption == CAPTION else args.caption
    elif args.images is None or args.trigger is None:
        raise ValueError(
            f"--images/--trigger: expected both (or --procedural_style), got {args.images!r}/{args.trigger!r}"
        )
    if args.rank < 1:
        raise ValueError(f"--rank: expected >= 1, got {args.rank}")
    if not 0.0 < args.validation_strength <= 1.0:
        raise ValueError(f"--validation_strength: expected 0 < strength <= 1, got {args.validation_strength}")
    if args.paired and args.procedural_style is None:
        raise ValueError("--paired: expected --procedural_style (its images' unstyled sources), got none")
    if args.paired_one_step:
        if not args.paired or args.paired_max_timestep is not None:
            raise ValueError(
                "--paired_one_step: expected --paired and no --paired_max_timestep (the step's timestep follows from "
                f"the validation strength and steps), got --paired {args.paired}, --paired_max_timestep "
                f"{args.paired_max_timestep}"
            )
        if int(args.validation_inference_steps * args.validation_strength) != 1:
            raise ValueError(
                "--paired_one_step: expected --validation_inference_steps x --validation_strength in [1, 2) (one "
                f"img2img step), got {args.validation_inference_steps} x {args.validation_strength}"
            )
    if not math.isfinite(args.pixel_loss_weight) or args.pixel_loss_weight < 0:
        raise ValueError(f"--pixel_loss_weight: expected a finite number >= 0, got {args.pixel_loss_weight}")
    args.smoke_matte = check_smoke_matte(args.smoke_matte, "--smoke_matte")
    args.style_name = args.style_name or args.procedural_style or args.trigger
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
    """The U-Net's LoRA as `save_lora_weights` writes it (pytorch_lora_weights.safetensors), peft's key names kept:
    `convert_state_dict_to_diffusers` renames only the attention layers' keys (`to_q.lora.down`), and a file that
    mixes both namings loads in diffusers without its attention LoRA, silently."""
    layers = get_peft_model_state_dict(unet)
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

    def restyle(image: torch.Tensor) -> torch.Tensor:
        styled = pipe(
            prompt=[val["prompt"]] * image.shape[0],
            image=image,
            strength=args.validation_strength,
            num_inference_steps=args.validation_inference_steps,
            guidance_scale=args.validation_guidance_scale,
            generator=torch.Generator().manual_seed(args.seed),
            output_type="pt",
        ).images.cpu()
        return styled if args.smoke_matte is None else hold_to_smoke(styled, image.cpu(), args.smoke_matte)

    images = [val["image"]] + ([val["frames"]] if "frames" in val else [])
    styled = [restyle(x) for x in images]
    unet.disable_adapters()
    plain = [restyle(x) for x in images]
    unet.enable_adapters()
    unet.train()
    values["lora_effect"] = float((styled[0] - plain[0]).abs().mean())
    shown = {"restyled": torch.cat([val["image"][0].cpu(), plain[0][0], styled[0][0]], dim=-1)}  # input | base | LoRA
    if "frames" in val:  # vs the procedural style's exact answer

        def hwc(x: torch.Tensor) -> np.ndarray:
            return x.permute(0, 2, 3, 1).float().numpy()

        for key, out in (("style_psnr", styled[1]), ("style_psnr_lora_off", plain[1])):
            values[key] = float(np.mean(style_scores(hwc(out), val["targets"])["psnr"]))
        values["style_psnr_unstyled"] = float(np.mean(style_scores(hwc(val["frames"].cpu()), val["targets"])["psnr"]))
        values["style_mask_iou"] = float(np.mean(shape_kept(hwc(styled[1]), hwc(val["frames"].cpu()))))
    return values, shown


def write_style_record(folder: str, args: argparse.Namespace, prompt: str, description: str | None) -> None:
    """final/style.json: what `LoRAStyleStep` needs to use the LoRA as it was validated (and how it was made)."""
    record = {
        "name": args.style_name,
        "trigger": args.trigger,
        "prompt": prompt,
        "strength": args.validation_strength,
        "lora_scale": 1.0,
        "num_inference_steps": args.validation_inference_steps,
        "guidance_scale": args.validation_guidance_scale,
        "procedural_style": args.procedural_style,
        "description": description,
        "rank": args.rank,
        "paired": args.paired,
        "paired_one_step": args.paired_one_step,
        "lora_targets": list(args.lora_targets),
    }
    if args.paired_one_step:
        record["timestep_spacing"] = ONE_STEP_SPACING
    if args.smoke_matte is not None:
        record["smoke_matte"] = list(args.smoke_matte)
    atomic_write_text(os.path.join(folder, STYLE_FILE), json.dumps(record, indent=1) + "\n")


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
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
        LoraConfig(
            r=args.rank, lora_alpha=args.rank, init_lora_weights="gaussian", target_modules=list(args.lora_targets)
        )
    )
    unet.train()
    noise_scheduler = DDPMScheduler.from_config(pipe.scheduler.config)
    if args.pixel_decoder is not None:  # validation (and the pixel loss) decode as the shipped style base will
        decoder = AutoencoderKL.from_pretrained(args.pixel_decoder, local_files_only=True)
        differ = latent_space_differences(vae, decoder)
        if differ:
            raise ValueError(
                f"--pixel_decoder {args.pixel_decoder}: expected an autoencoder on the base's latent space, got one "
                f"whose {', '.join(differ[:5])}{' ...' if len(differ) > 5 else ''} differ"
            )
        decoder.requires_grad_(False)
        pipe.vae = vae = decoder.to(accelerator.device).eval()  # same encoder: the latents below are unchanged

    # 2. Style images: latents (posterior moments) and caption embeddings, computed once
    factor = 2 ** (len(vae.config.block_out_channels) - 1)
    sample_size = unet.config.sample_size
    size = args.resolution or factor * (sample_size if isinstance(sample_size, int) else sample_size[0])
    style = get_style(args.procedural_style) if args.procedural_style else None
    if style is not None:
        args.images = str(Path(args.output_dir) / "style_images")
        if accelerator.is_main_process:
            write_style_images(style, args.data, args.num_style_images, args.images)
        accelerator.wait_for_everyone()
    images, captions = style_images(args.images, args.trigger, args.caption)
    image_paths = sorted(p for p in Path(args.images).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    num_train = noise_scheduler.config.num_train_timesteps
    max_t = min(args.paired_max_timestep or int(args.validation_strength * num_train), num_train - 1)
    if args.paired_one_step:  # validation samples as the style will, and the step's timestep is the one trained
        pipe.scheduler = type(pipe.scheduler).from_config(pipe.scheduler.config, timestep_spacing=ONE_STEP_SPACING)
        max_t = one_step_timestep(pipe.scheduler, args.validation_inference_steps, args.validation_strength)
    pixels = torch.stack([to_tensor(im, size) for im in images]).to(accelerator.device)  # (N, 3, S, S)
    with torch.no_grad():
        posterior = vae.encode(pixels).latent_dist
        flipped = vae.encode(pixels.flip(-1)).latent_dist if args.random_flip else posterior
        source = None
        if args.paired:  # the unstyled sources, same names, same flips
            sources = [PIL.Image.open(Path(args.images) / SOURCES / p.name).convert("RGB") for p in image_paths]
            source_pixels = torch.stack([to_tensor(im, size) for im in sources]).to(accelerator.device)
            source = vae.encode(source_pixels).latent_dist
            source_flipped = vae.encode(source_pixels.flip(-1)).latent_dist if args.random_flip else source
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
    if style is not None:  # val first frames and their exact styled answers
        frames = spread_frames(args.data, "val", args.num_validation_frames, first_frames=True)
        val["frames"] = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).to(accelerator.device)
        val["targets"] = np.stack([style(f) for f in frames])

    # 3. Optimizer over the LoRA only, EMA of it (registered with accelerate), hooks writing LoRA folders
    lora_parameters = trainable_parameters(unet)
    ema = EMAModel(lora_parameters, decay=args.ema_decay) if args.use_ema else None
    ckpt.register_checkpoint_hooks(
        accelerator, {"unet_lora": ckpt.CheckpointedModel(unet, save=save_lora, load=load_lora)}
    )
    unet, optimizer, train_dataloader, lr_scheduler = prepare_training(
        accelerator, unet, lora_parameters, train_dataloader, args, ema
    )
    if ema is not None:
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
            if source is None:
                timesteps = sample_timesteps(latents.shape[0], noise_scheduler).to(latents.device)
                noisy = noise_scheduler.add_noise(latents, noise, timesteps)
            else:
                src_mean, src_std = source.mean[i], source.std[i]
                if args.random_flip:
                    src_mean = torch.where(flip, source_flipped.mean[i], src_mean)
                    src_std = torch.where(flip, source_flipped.std[i], src_std)
                src = scale_latents(vae, src_mean + src_std * torch.randn_like(src_mean))
                if args.paired_one_step:  # x_t of the source itself at the step's t (mix 1)
                    timesteps = torch.full((latents.shape[0],), max_t, dtype=torch.long, device=latents.device)
                    mix = torch.ones(latents.shape[0], device=latents.device)
                else:
                    timesteps = sample_timesteps(latents.shape[0], noise_scheduler, high=max_t + 1).to(latents.device)
                    mix = torch.rand(latents.shape[0], device=latents.device)
                noisy, noise = paired_noisy_latents(latents, src, noise, timesteps, noise_scheduler, max_t, mix)
            prediction = unet(noisy, timesteps, encoder_hidden_states=embeds[i]).sample
            loss = denoising_loss(prediction, prediction_target(noise_scheduler, latents, noise, timesteps))
            if args.pixel_loss_weight > 0:  # what the decoder draws from the x0 this prediction implies
                x0 = predicted_sample(noise_scheduler, noisy, prediction, timesteps)
                target = pixels[i] if not args.random_flip else torch.where(flip, pixels[i].flip(-1), pixels[i])
                drawn = vae.decode(unscale_latents(vae, x0.to(vae.dtype))).sample
                loss = loss + args.pixel_loss_weight * torch.nn.functional.mse_loss(drawn.float(), target.float())
            optimizer_step(accelerator, loss, lora_parameters, optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, lora_params())])
    run.close()

    # 6. Final: EMA weights, a last validation, the LoRA folder (written last)
    def save(folder: str) -> None:
        save_lora(unwrapped, folder)
        write_style_record(folder, args, captions[0], style.description if style else None)

    run.finish(save, validate, [(ema, lora_params())], captions=captions, resolution=size)


if __name__ == "__main__":
    main(parse_args())
