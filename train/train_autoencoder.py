"""Train one of the stack's KL autoencoders (Rombach et al. 2022) on the smoke dataset.

    accelerate launch train/train_autoencoder.py --target psi --data DATA --output_dir OUT/psi_vae

`--target` picks the data and the preset component (Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6):
  psi            ψ / psi_scale of every stored frame   -> StreamFunctionAutoencoderKL (stage "stream" `vae`;
                                                          psi_scale = the train split's max |ψ|, in its config)
  sketch         streamline sketches, 2 s - 1          -> AutoencoderKL ("stream" `cond_vae`, the ψ LDM's condition)
  masked_sketch  masked sketches of the pairs, 2 s - 1  -> AutoencoderKL ("first_frame" `cond_vae`)
  frame          every stored RGB frame in [-1, 1]      -> AutoencoderKL ("first_frame" `vae`)
  video_frame    the same frames                      -> AutoencoderKL (the video `vae`, also the base image
                                                          U-Net's; one folder serves both when a preset gives the
                                                          two the same architecture, as `tiny` does; `cpu` gives
                                                          the first frame a finer latent)
`--recolour_copies K` (frame targets) adds K recoloured versions of every training frame (`sim.recolour`: the same
smoke in other named colours over other named backgrounds, the renderer's exact compositing), so the autoencoder sees
every colour over every background, not only the pairs the scenes happened to draw; validation stays on real frames.
`--style_copies NAME ...` (frame targets) adds every frame (and every recoloured copy) once more per named procedural
style (`sim/procedural_style.py`), validation too: with `--train_decoder_only`, a decoder for the style step's
img2img base that draws the styles' paper and outlines back as they are (the latent space unchanged).
Loss: MSE of the reconstruction from a posterior sample + `kl_weight` x KL. At the end the latent statistics
of the train split are measured (posterior modes, as the pipelines encode) and written into the config:
`scaling_factor` = 1 / std and `shift_factor` = mean, so the LDMs see zero-mean unit-variance latents (SD's
0.18215 does not fit these autoencoders). The frame autoencoder gets no shift by default (`--latent_shift`):
it also serves diffusers' own SD-layout pipelines (the base image U-Net's folder, img2img for the style LoRA),
which divide by `scaling_factor` and ignore `shift_factor`. final/ = the autoencoder's save_pretrained folder.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import AutoencoderKL
from diffusers.training_utils import EMAModel
from torch.utils.data import DataLoader, Dataset

from smoke_video.eval.colour_match import classify_frame
from smoke_video.eval.psi_agreement import pearson
from smoke_video.image_range import from_signed, to_signed, unit_rgb
from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines import presets
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.procedural_style import get_style
from smoke_video.sim.recolour import RecolouredDataset
from smoke_video.train import checkpointing as ckpt
from smoke_video.train import metrics
from smoke_video.train.args import parse_with_config, script_parser
from smoke_video.train.bookkeeping import Bookkeeping
from smoke_video.train.objectives import check_smoke_weight, smoke_pixel_weights
from smoke_video.train.runtime import make_accelerator, make_dataloader, optimizer_step, prepare_training


@dataclass(frozen=True)
class Target:
    """What one `--target` trains: reader kind, sample field, preset component and class."""

    kind: str  # SmokeDataset kind
    field: str  # sample key
    stage: str  # presets.STAGES entry the autoencoder belongs to
    key: str  # its component in that stage
    model_cls: type  # AutoencoderKL or StreamFunctionAutoencoderKL


TARGETS = {
    "psi": Target("sketch_to_psi", "psi", "stream", "vae", StreamFunctionAutoencoderKL),
    "sketch": Target("sketch_to_psi", "sketch", "stream", "cond_vae", AutoencoderKL),
    "masked_sketch": Target("masked_sketch_to_frame", "masked_sketch", "first_frame", "cond_vae", AutoencoderKL),
    "frame": Target("video", "video", "first_frame", "vae", AutoencoderKL),
    "video_frame": Target("video", "video", "video", "vae", AutoencoderKL),
}
FRAME_TARGETS = ("frame", "video_frame")  # RGB smoke frames: PSNR and colour validation, `--smoke_weight`


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser, group = script_parser("Train a KL autoencoder (psi, sketch, masked sketch or frame).", "autoencoder")
    group.add_argument("--target", type=str, default=None, choices=sorted(TARGETS), help="What to encode.")
    group.add_argument("--kl_weight", type=float, default=1e-6, help="Weight of the KL term (Rombach et al.: 1e-6).")
    group.add_argument(
        "--latent_stat_samples", type=int, default=1024, help="Train samples encoded to measure the latent scale."
    )
    group.add_argument(
        "--latent_shift",
        type=str,
        default="auto",
        choices=["auto", "on", "off"],
        help="Store the latent mean as shift_factor [auto: on, except for the frame targets: diffusers' SD "
        "pipelines ignore it].",
    )
    group.add_argument(
        "--smoke_weight",
        type=float,
        default=0.0,
        help="frame targets: weight each pixel's error by 1 + this x its RGB distance from the frame's background "
        "(the median of its border): the smoke, a few %% of the pixels, then counts [0: plain MSE].",
    )
    group.add_argument(
        "--smoke_weight_full_at",
        type=float,
        default=None,
        help="frame targets: the RGB distance from the background at which a pixel gets the whole --smoke_weight; "
        "nearer pixels get a proportional share, so thin smoke counts as much as thick [none: 1 + smoke_weight x "
        "the distance itself].",
    )
    group.add_argument(
        "--recolour_copies",
        type=int,
        default=0,
        help="frame targets: add this many recoloured versions of every training frame (sim/recolour.py: other "
        "named smoke colours and backgrounds, composited exactly as the renderer does) [0: the frames as stored].",
    )
    group.add_argument(
        "--style_copies",
        nargs="*",
        default=[],
        metavar="STYLE",
        help="frame targets: add every frame once more through each named procedural style (sim/procedural_style.py"
        ", e.g. inkwash pencil), validation too [none].",
    )
    group.add_argument(
        "--init_from", type=str, default=None, help="Start from this trained autoencoder folder (its config)."
    )
    group.add_argument(
        "--train_decoder_only",
        action="store_true",
        help="With --init_from: train the decoder alone; the encoder, the latent space and its scale stay as they "
        "are, so every model trained on these latents keeps working (SD's fine-tuned VAE decoders).",
    )
    group.add_argument("--num_validation_samples", type=int, default=64, help="Validation split samples scored.")
    group.add_argument("--num_validation_images", type=int, default=4, help="Reconstructions saved per validation.")
    parser.set_defaults(
        train_batch_size=16, learning_rate=1e-3, max_train_steps=1000, checkpointing_steps=250, validation_steps=250
    )
    args = parse_with_config(parser, argv, required=("data", "output_dir", "target"))
    check_smoke_weight(args.smoke_weight, args.smoke_weight_full_at)
    if args.smoke_weight > 0.0 and args.target not in FRAME_TARGETS:
        raise ValueError(
            f"--smoke_weight: expected --target frame or video_frame (RGB smoke over a background), got {args.target!r}"
        )
    if args.recolour_copies < 0:
        raise ValueError(f"--recolour_copies: expected >= 0, got {args.recolour_copies}")
    if args.recolour_copies > 0 and args.target not in FRAME_TARGETS:
        raise ValueError(
            f"--recolour_copies: expected --target frame or video_frame (rendered smoke frames), got {args.target!r}"
        )
    if args.style_copies and args.target not in FRAME_TARGETS:
        raise ValueError(
            f"--style_copies: expected --target frame or video_frame (rendered smoke frames), got {args.target!r}"
        )
    for name in args.style_copies:
        get_style(name)  # a bad name is one clear error naming the known styles
    if args.train_decoder_only and args.init_from is None:
        raise ValueError("--train_decoder_only: expected --init_from FOLDER (a trained autoencoder), got none")
    if args.init_from is not None and not os.path.isfile(os.path.join(args.init_from, "config.json")):
        raise ValueError(f"--init_from: expected an autoencoder folder with config.json, got {args.init_from!r}")
    return args


class AutoencoderInputs(Dataset):
    """The encoder inputs of one target: (C, H, W) tensors, ψ / psi_scale, sketches 2 s - 1, frames in [-1, 1]."""

    def __init__(
        self,
        root: str,
        target: str,
        split: str,
        psi_scale: float = 1.0,
        recolour_copies: int = 0,
        seed: int = 0,
        style_copies: Sequence[str] = (),
    ) -> None:
        spec = TARGETS[target]
        if spec.kind == "video":  # every stored frame: one-frame windows, one per frame
            self.samples = SmokeDataset(root, "video", split, sample_frames=1, sample_stride=1, window_step=1)
        else:
            self.samples = SmokeDataset(root, spec.kind, split)
        if recolour_copies:
            if target not in FRAME_TARGETS:
                raise ValueError(f"AutoencoderInputs: recolouring needs a frame target, got {target!r}")
            self.samples = RecolouredDataset(self.samples, recolour_copies, seed)
        if style_copies and target not in FRAME_TARGETS:
            raise ValueError(f"AutoencoderInputs: style copies need a frame target, got {target!r}")
        self.styles = [get_style(name) for name in style_copies]
        self.target, self.field, self.psi_scale = target, spec.field, psi_scale

    def __len__(self) -> int:
        return len(self.samples) * (1 + len(self.styles))

    def __getitem__(self, index: int) -> torch.Tensor:
        if not 0 <= index < len(self):
            raise IndexError(f"AutoencoderInputs: index {index} out of range for {len(self)} items")
        copy, index = divmod(index, len(self.samples))
        if copy:  # item k n + i: frame i through the k-th style, back in [-1, 1]
            frame = unit_rgb(self.samples[index][self.field][0]).permute(1, 2, 0).numpy()
            return to_signed(torch.from_numpy(self.styles[copy - 1](frame)).permute(2, 0, 1))
        x = self.samples[index][self.field]
        if self.target == "psi":
            return x / self.psi_scale  # (1, H, W), in [-1, 1]
        if self.target in FRAME_TARGETS:
            return x[0]  # (3, H, W) of the one-frame window
        return x * 2.0 - 1.0  # sketches: strokes 1, background -1


def build_autoencoder(args: argparse.Namespace, psi_scale: float) -> AutoencoderKL:
    """The preset's architecture with random weights (`torch.manual_seed(args.seed)` first), or `--init_from`'s."""
    spec = TARGETS[args.target]
    if args.init_from is not None:
        return spec.model_cls.from_pretrained(args.init_from)
    config = dict(presets.stage_config(spec.stage, presets.resolve_config(args.model_preset))[spec.key])
    if args.target == "psi":
        config["psi_scale"] = psi_scale
    torch.manual_seed(args.seed)
    return spec.model_cls(**config)


class AutoencoderLoss(torch.nn.Module):
    """The training objective as a module, so DDP sees one `forward` (encode + decode + KL) and syncs its gradients.

    loss = MSE(D(z), x) with z ~ q(z | x) (reparameterised) + kl_weight * KL(q || N(0, I)) per latent element.
    """

    def __init__(
        self, vae: AutoencoderKL, kl_weight: float, smoke_weight: float = 0.0, full_at: float | None = None
    ) -> None:
        super().__init__()
        self.vae, self.kl_weight, self.smoke_weight, self.full_at = vae, kl_weight, smoke_weight, full_at

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        posterior = self.vae.encode(x).latent_dist
        reconstruction = self.vae.decode(posterior.sample()).sample
        kl = posterior.kl().mean() / math.prod(posterior.mean.shape[1:])
        error = (reconstruction.float() - x.float()) ** 2
        if self.smoke_weight > 0.0:
            error = error * smoke_pixel_weights(x, self.smoke_weight, self.full_at)
        return error.mean() + self.kl_weight * kl


def colour_agreement_of_round_trip(recon: torch.Tensor, inputs: torch.Tensor) -> dict[str, float]:
    """Share of frames (N, 3, H, W) in [-1, 1] whose round trip shows the background / smoke colour (in the prompt's
    words, `eval.colour_match.classify_frame`) that the input frame shows: the autoencoder's part of prompt fidelity."""

    def unit(x: torch.Tensor) -> np.ndarray:
        return unit_rgb(x).permute(0, 2, 3, 1).numpy()

    seen = [classify_frame(f) for f in unit(inputs)]
    back = [classify_frame(f) for f in unit(recon)]
    return {
        "background_agreement": float(np.mean([a.background == b.background for a, b in zip(seen, back)])),
        "smoke_colour_agreement": float(np.mean([a.smoke_colour == b.smoke_colour for a, b in zip(seen, back)])),
    }


def validation_batch(dataset: Dataset, n: int) -> torch.Tensor:
    """`n` samples spread evenly over the split (every scene represented), stacked (N, C, H, W)."""
    indices = np.unique(np.linspace(0, len(dataset) - 1, num=min(n, len(dataset))).round().astype(int))
    return torch.stack([dataset[int(i)] for i in indices])


@torch.no_grad()
def log_validation(
    vae: AutoencoderKL, inputs: torch.Tensor, target: str, num_images: int, device: torch.device
) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    """Reconstruct the validation inputs from their posterior modes: the target's metrics and a few images."""
    vae.eval()
    recon = torch.cat([vae.decode(vae.encode(x).latent_dist.mode()).sample for x in inputs.to(device).split(16)])
    recon, inputs = recon.float().cpu(), inputs.float().cpu()
    vae.train()
    values = {"mse": float(F.mse_loss(recon, inputs))}
    if target == "psi":
        values["psi_pearson"] = float(pearson(recon[:, 0].double().numpy(), inputs[:, 0].double().numpy()).mean())
    elif target in FRAME_TARGETS:
        values["psnr"] = float(metrics.psnr(from_signed(recon), from_signed(inputs)).mean())
        values.update(colour_agreement_of_round_trip(recon, inputs))
    else:
        values["mse_all_background"] = float(F.mse_loss(torch.full_like(inputs, -1.0), inputs))  # the floor
    images = {}
    for i in range(min(num_images, len(inputs))):
        pair = torch.cat([inputs[i], recon[i]], dim=-1)  # (C, H, 2W): input | reconstruction
        if target == "psi":
            scale = float(pair.abs().max()) or 1.0
            images[f"sample_{i}"] = from_signed(pair / scale)
        else:
            images[f"sample_{i}"] = unit_rgb(pair)
    return values, images


@torch.no_grad()
def measure_latent_statistics(vae: AutoencoderKL, loader: DataLoader, max_samples: int, device: torch.device):
    """Mean and std of the posterior modes over up to `max_samples` inputs (all latent channels pooled)."""
    vae.eval()
    total, total_sq, count, seen = 0.0, 0.0, 0, 0
    for x in loader:
        x = x[: max_samples - seen]
        z = vae.encode(x.to(device, vae.dtype)).latent_dist.mode().double()
        total += float(z.sum())
        total_sq += float((z * z).sum())
        count += z.numel()
        seen += x.shape[0]
        if seen >= max_samples:
            break
    vae.train()
    mean = total / count
    std = math.sqrt(max(total_sq / count - mean * mean, 1e-12))
    return mean, std


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    start = time.perf_counter()

    # 1. Data: ψ is normalised by the train split's max |ψ|, the constant the autoencoder stores.
    psi_scale = SmokeDataset(args.data, "sketch_to_psi", "train").psi_abs_max if args.target == "psi" else 1.0
    train_dataset = AutoencoderInputs(
        args.data, args.target, "train", psi_scale, args.recolour_copies, args.seed, args.style_copies
    )
    val_inputs = validation_batch(
        AutoencoderInputs(args.data, args.target, "val", psi_scale, style_copies=args.style_copies),
        args.num_validation_samples,
    )
    train_dataloader = make_dataloader(train_dataset, args)

    # 2. Model, EMA, optimizer, schedule
    vae = build_autoencoder(args, psi_scale)
    vae.train()
    if args.train_decoder_only:  # the encoder and quant_conv (the latent space) stay as loaded
        vae.requires_grad_(False)
        vae.decoder.requires_grad_(True)
        vae.post_quant_conv.requires_grad_(True)
        vae.encoder.eval()
    ema = None
    if args.use_ema:
        ema = EMAModel(vae.parameters(), decay=args.ema_decay, model_cls=type(vae), model_config=vae.config)
    objective = AutoencoderLoss(vae, args.kl_weight, args.smoke_weight, args.smoke_weight_full_at)
    checkpointed = ckpt.CheckpointedModel(
        objective,
        save=lambda module, folder: module.vae.save_pretrained(folder),
        load=lambda module, folder: ckpt.load_model_pretrained(module.vae, folder),
        ema=ema,
    )
    ckpt.register_checkpoint_hooks(accelerator, {"vae": checkpointed})
    objective, optimizer, train_dataloader, lr_scheduler = prepare_training(
        accelerator, objective, [p for p in vae.parameters() if p.requires_grad], train_dataloader, args, ema
    )

    # 3. Resume, logs
    run = Bookkeeping(accelerator, args, "train_autoencoder.py", start, psi_scale=psi_scale)
    unwrapped = accelerator.unwrap_model(objective).vae

    def validate(step: int) -> dict:  # with the weights final/ gets
        return run.validate(
            step,
            lambda: log_validation(unwrapped, val_inputs, args.target, args.num_validation_images, accelerator.device),
            [(ema, unwrapped.parameters())],
        )

    # 4. Train
    for x in run.batches(train_dataloader):
        with accelerator.accumulate(objective):
            loss = objective(x)
            optimizer_step(accelerator, loss, objective.parameters(), optimizer, lr_scheduler, args.max_grad_norm)
        if run.end_batch(loss):
            run.end_step(lr_scheduler.get_last_lr()[0], validate, [(ema, unwrapped.parameters())])
    run.close()

    # 5. Final: EMA weights, the measured latent scale, a last validation, final/ (written last)
    accelerator.wait_for_everyone()
    if ema is not None:
        ema.copy_to(unwrapped.parameters())
    stat_loader = DataLoader(train_dataset, batch_size=32, shuffle=False)
    mean, std = measure_latent_statistics(unwrapped, stat_loader, args.latent_stat_samples, accelerator.device)
    use_shift = args.latent_shift == "on" or (args.latent_shift == "auto" and args.target not in FRAME_TARGETS)
    if not args.train_decoder_only:  # a kept encoder keeps its latent scale (the models trained on it use it)
        unwrapped.register_to_config(scaling_factor=1.0 / std, shift_factor=mean if use_shift else None)
    psi = psi_scale if args.target == "psi" else None
    run.finish(
        unwrapped.save_pretrained, validate, target=args.target, latent_mean=mean, latent_std=std, psi_scale=psi
    )


if __name__ == "__main__":
    main(parse_args())
