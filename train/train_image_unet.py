"""Train the text-conditioned base image U-Net on smoke frames (the stand-in for SD1.5's U-Net).

    accelerate launch train/train_image_unet.py --vae OUT/frame_vae/final --data DATA --output_dir OUT/image_unet

We have no SD1.5 weights, so the video model's image U-Net (AnimateDiff's frozen base, Dissertation Sec. 7.1.3)
is trained here as in diffusers' `examples/text_to_image`: every stored frame, encoded by the frozen frame
autoencoder (a posterior sample, scaled by its measured `scaling_factor`), is noised and a
`UNet2DConditionModel` (the preset's `unet.unet2d`) predicts the DDPM target given the CLIP embeddings of the
frame's prompt. The text encoder is the preset's CLIP with the random weights of the preset pipeline of the same
seed (`components.build_stage_components`), frozen: distinct prompts still give distinct embeddings; with the
offline tokenizer; `--prompt_dropout` replaces prompts by "" so
classifier-free guidance works. Validation: the denoising loss of validation frames at t = 500 with fixed noise,
and `StableDiffusionPipeline` samples of validation prompts. final/ = an SD1.5-layout folder (unet/, vae/,
text_encoder/, tokenizer/, scheduler/, model_index.json of `StableDiffusionPipeline`), what
`MotionControlVideoPipeline.from_sd15` and train_video.py's `--image_unet` read.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from diffusers import AutoencoderKL, DDPMScheduler, StableDiffusionPipeline, UNet2DConditionModel
from diffusers.training_utils import EMAModel
from torch.utils.data import DataLoader, Dataset, TensorDataset
from transformers import CLIPTextModel, CLIPTokenizer

from smoke_video.image_range import from_signed
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import build_scheduler, build_stage_components, build_tokenizer
from smoke_video.pipelines.latents import scale_latents
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.train import checkpointing as ckpt
from smoke_video.train.args import parse_with_config, script_parser
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import denoising_loss, prediction_target, sample_timesteps
from smoke_video.train.runtime import make_accelerator, make_dataloader, optimizer_step, prepare_training


VALIDATION_TIMESTEP = 500


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser, group = script_parser("Train the text-conditioned base image U-Net on smoke frames.", "image U-Net")
    group.add_argument("--vae", type=str, default=None, help="Frame autoencoder folder (train_autoencoder final/).")
    group.add_argument(
        "--prediction_type", type=str, default=None, choices=["epsilon", "v_prediction"], help="[the preset's]"
    )
    group.add_argument(
        "--prompt_dropout", type=float, default=0.1, help="Probability of training on the empty prompt."
    )
    group.add_argument(
        "--cache_latents",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Encode the frames once with the frozen autoencoder (and each distinct prompt once).",
    )
    group.add_argument("--num_validation_samples", type=int, default=32, help="Validation frames in the t=500 loss.")
    group.add_argument("--num_validation_images", type=int, default=4, help="Validation prompts sampled as images.")
    group.add_argument("--validation_inference_steps", type=int, default=25)
    group.add_argument("--validation_guidance_scale", type=float, default=3.0)
    parser.set_defaults(
        train_batch_size=32, learning_rate=1e-3, max_train_steps=3000, checkpointing_steps=500, validation_steps=500
    )
    args = parse_with_config(parser, argv, required=("data", "output_dir", "vae"))
    if not 0.0 <= args.prompt_dropout < 1.0:
        raise ValueError(f"--prompt_dropout: expected a probability in [0, 1), got {args.prompt_dropout}")
    return args


def build_text_encoder(model_preset: str, seed: int) -> CLIPTextModel:
    """The preset's CLIP text encoder with the random weights `SmokeVideoPipeline.from_preset(preset, seed)` has, frozen."""
    text_encoder = build_stage_components("video", model_preset, seed)["text_encoder"]
    text_encoder.requires_grad_(False)
    return text_encoder.eval()


@torch.no_grad()
def embed_prompts(text_encoder: CLIPTextModel, tokenizer: CLIPTokenizer, prompts: list[str], device) -> torch.Tensor:
    """CLIP last hidden states (P, L, D) of padded prompts, as the pipelines' `encode_prompt` computes them."""
    ids = tokenizer(
        prompts, padding="max_length", max_length=tokenizer.model_max_length, truncation=True, return_tensors="pt"
    )
    return torch.cat([text_encoder(chunk.to(device))[0] for chunk in ids.input_ids.split(64)])


class FramesWithPrompts(Dataset):
    """Every stored frame of a split (3, H, W) in [-1, 1] with the index of its prompt in `self.prompts` (0 = "")."""

    def __init__(self, root: str, split: str) -> None:
        self.samples = SmokeDataset(root, "video", split, sample_frames=1, sample_stride=1, window_step=1)
        self.prompts = [""] + sorted({entry["prompt"] for entry in self.samples.scenes})
        self._index = {p: i for i, p in enumerate(self.prompts)}

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, int]:
        sample = self.samples[index]
        return sample["video"][0], self._index[sample["prompt"]]


@torch.no_grad()
def cache_latents(dataset: FramesWithPrompts, vae: AutoencoderKL, device) -> TensorDataset:
    """(posterior mean, posterior std, prompt index) of every frame, encoded once."""
    means, stds, prompt_ids = [], [], []
    for frames, ids in DataLoader(dataset, batch_size=64, shuffle=False):
        posterior = vae.encode(frames.to(device, vae.dtype)).latent_dist
        means.append(posterior.mean.cpu())
        stds.append(posterior.std.cpu())
        prompt_ids.append(ids)
    return TensorDataset(torch.cat(means), torch.cat(stds), torch.cat(prompt_ids))


def training_inputs(batch, vae: AutoencoderKL, prompt_embeds: torch.Tensor, prompt_dropout: float):
    """A batch -> (scaled latents z ~ q(z | x), text embeddings with `prompt_dropout` of them replaced by "")."""
    if len(batch) == 3:
        mean, std, ids = batch
    else:
        frames, ids = batch
        with torch.no_grad():
            posterior = vae.encode(frames.to(vae.dtype)).latent_dist
        mean, std = posterior.mean, posterior.std
    latents = scale_latents(vae, mean + std * torch.randn_like(mean))
    drop = torch.rand(ids.shape[0], device=ids.device) < prompt_dropout
    ids = torch.where(drop, torch.zeros_like(ids), ids)  # index 0 is the empty prompt
    return latents, prompt_embeds[ids.to(prompt_embeds.device)]


def validation_set(root: str, n: int, vae: AutoencoderKL, text_encoder, tokenizer, seed: int, device) -> dict:
    """`n` validation frames spread over the split: scaled latent modes, their prompts' embeddings, fixed noise."""
    dataset = FramesWithPrompts(root, "val")
    indices = np.unique(np.linspace(0, len(dataset) - 1, num=min(n, len(dataset))).round().astype(int))
    frames = torch.stack([dataset[int(i)][0] for i in indices])
    prompts = [dataset.samples[int(i)]["prompt"] for i in indices]
    # The prompts sampled as images: distinct ones first.
    distinct = list(dict.fromkeys(prompts))
    image_prompts = (distinct * n)[: min(n, len(prompts))]
    with torch.no_grad():
        latents = scale_latents(vae, vae.encode(frames.to(device, vae.dtype)).latent_dist.mode())
    generator = torch.Generator().manual_seed(seed)
    return {
        "latents": latents,
        "embeds": embed_prompts(text_encoder, tokenizer, prompts, device),
        "noise": torch.randn(latents.shape, generator=generator).to(device),
        "prompts": prompts,
        "image_prompts": image_prompts,
        "frames": from_signed(frames),
    }


@torch.no_grad()
def log_validation(pipe: StableDiffusionPipeline, noise_scheduler, val: dict, args: argparse.Namespace):
    """Loss at t = 500 with fixed noise (ε units of the prediction type), and a few prompts sampled."""
    unet = pipe.unet
    unet.eval()
    t = torch.full((val["latents"].shape[0],), VALIDATION_TIMESTEP, device=val["latents"].device, dtype=torch.long)
    noisy = noise_scheduler.add_noise(val["latents"], val["noise"], t)
    prediction = unet(noisy, t, encoder_hidden_states=val["embeds"]).sample
    loss = denoising_loss(prediction, prediction_target(noise_scheduler, val["latents"], val["noise"], t))
    values = {f"val_loss_t{VALIDATION_TIMESTEP}": float(loss)}
    images = {}
    prompts = val["image_prompts"][: args.num_validation_images]
    if prompts:
        height, width = val["frames"].shape[-2:]
        generator = torch.Generator().manual_seed(args.seed)
        out = pipe(
            prompts,
            height=height,
            width=width,
            num_inference_steps=args.validation_inference_steps,
            guidance_scale=args.validation_guidance_scale,
            generator=generator,
            output_type="pt",
        ).images.cpu()
        for i, prompt in enumerate(prompts):  # a validation frame of that prompt | a sample of the prompt
            frame = val["frames"][val["prompts"].index(prompt)]
            images[f"sample_{i}"] = torch.cat([frame, out[i].float()], dim=-1)
        values["prompts"] = prompts
    unet.train()
    return values, images


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    start = time.perf_counter()
    config = presets.resolve_config(args.model_preset)

    # 1. Frozen autoencoder and text encoder, data, the U-Net from the preset
    vae = AutoencoderKL.from_pretrained(args.vae).to(accelerator.device)
    vae.requires_grad_(False)
    vae.eval()
    tokenizer = build_tokenizer(config)
    text_encoder = build_text_encoder(args.model_preset, args.seed).to(accelerator.device)
    frames = FramesWithPrompts(args.data, "train")
    prompt_embeds = embed_prompts(text_encoder, tokenizer, frames.prompts, accelerator.device)  # (P, L, D)
    train_dataset = cache_latents(frames, vae, accelerator.device) if args.cache_latents else frames
    train_dataloader = make_dataloader(train_dataset, args)
    val = validation_set(
        args.data, args.num_validation_samples, vae, text_encoder, tokenizer, args.seed, accelerator.device
    )
    unet_config = dict(config["unet"]["unet2d"])
    if unet_config.get("cross_attention_dim") != text_encoder.config.hidden_size:
        raise ValueError(
            f"--model_preset: expected unet2d.cross_attention_dim = text_encoder.hidden_size = "
            f"{text_encoder.config.hidden_size}, got {unet_config.get('cross_attention_dim')}"
        )
    unet_config["sample_size"] = frames.samples.config.height // 2 ** (len(vae.config.block_out_channels) - 1)
    torch.manual_seed(args.seed)
    unet = UNet2DConditionModel(**unet_config)
    unet.train()
    scheduler_config = dict(config["scheduler"])
    if args.prediction_type is not None:
        scheduler_config["prediction_type"] = args.prediction_type
    inference_scheduler = build_scheduler(scheduler_config)
    noise_scheduler = DDPMScheduler.from_config(inference_scheduler.config)

    # 2. EMA, optimizer, schedule, hooks
    ema = None
    if args.use_ema:
        ema = EMAModel(
            unet.parameters(), decay=args.ema_decay, model_cls=UNet2DConditionModel, model_config=unet.config
        )
    ckpt.register_checkpoint_hooks(accelerator, {"unet": ckpt.CheckpointedModel(unet, ema=ema)})
    unet, optimizer, train_dataloader, lr_scheduler = prepare_training(
        accelerator, unet, unet.parameters(), train_dataloader, args, ema
    )

    # 3. Resume
    run = Bookkeeping(accelerator, args, "train_image_unet.py", start)
    unwrapped = accelerator.unwrap_model(unet)
    pipe = StableDiffusionPipeline(
        vae=vae,
        text_encoder=text_encoder,
        tokenizer=tokenizer,
        unet=unwrapped,
        scheduler=inference_scheduler,
        safety_checker=None,
        feature_extractor=None,
        requires_safety_checker=False,
    )
    pipe.set_progress_bar_config(disable=True)

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(
            step, lambda: log_validation(pipe, noise_scheduler, val, args), [(ema, unwrapped.parameters())]
        )

    # 4. Train
    for batch in run.batches(train_dataloader):
        with accelerator.accumulate(unet):
            latents, encoder_hidden_states = training_inputs(batch, vae, prompt_embeds, args.prompt_dropout)
            noise = torch.randn_like(latents)
            timesteps = sample_timesteps(latents.shape[0], noise_scheduler).to(latents.device)
            noisy = noise_scheduler.add_noise(latents, noise, timesteps)
            prediction = unet(noisy, timesteps, encoder_hidden_states=encoder_hidden_states).sample
            loss = denoising_loss(prediction, prediction_target(noise_scheduler, latents, noise, timesteps))
            optimizer_step(accelerator, loss, unet.parameters(), optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, unet.parameters())])
    run.close()

    # 5. Final: EMA weights, a last validation, the SD1.5-layout folder (written last)
    text_encoder_record = f"random CLIP of preset {args.model_preset!r}, seed {args.seed}, frozen"
    run.finish(pipe.save_pretrained, validate, [(ema, unwrapped.parameters())], text_encoder=text_encoder_record)


if __name__ == "__main__":
    main(parse_args())
