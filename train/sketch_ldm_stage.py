"""The sketch stages' training setup: the two tasks, their shared flags, frozen autoencoders, U-Net, pipeline.

Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6: the frozen condition autoencoder encodes the sketch (posterior mode,
`latents.encode_sketch_condition`, as the pipelines do), the frozen target autoencoder encodes ψ / psi_scale or
the first frame (a posterior sample), both latents are scaled with the autoencoders' measured `shift_factor` /
`scaling_factor`, and a `UNet2DModel` (the preset's `psi_unet` / `frame_unet`) learns the DDPM objective
(`objectives.conditional_ldm_loss`; ε by default, `--prediction_type v_prediction` changes it and is saved with
the scheduler). final/ of either script is the stage pipeline's save_pretrained folder (the trained U-Net - and
text encoder and tokenizer for the first frame - the two autoencoders, the preset's scheduler), loadable by that
class and by `SmokeVideoPipeline.from_config({"pretrained": {"stream" | "first_frame": final}})`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
from diffusers import AutoencoderKL, DiffusionPipeline, UNet2DModel
from diffusers.training_utils import EMAModel

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import build_scheduler
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import check_guidance_scale, check_num_inference_steps
from smoke_video.pipelines.pipeline_sketch_to_first_frame import SketchToFirstFramePipeline
from smoke_video.pipelines.pipeline_sketch_to_stream import SketchToStreamPipeline
from smoke_video.pipelines.pipeline_smoke_video import STAGE_SAMPLING_DEFAULTS
from smoke_video.train.args import add_common_args
from smoke_video.train.runtime import freeze


@dataclass(frozen=True)
class Task:
    """One sketch stage's training: reader kind, condition and target fields, preset keys, target autoencoder and pipeline classes."""

    kind: str
    cond_field: str
    target_field: str
    stage: str  # presets.STAGES entry
    vae_cls: type
    pipeline_cls: type
    uses_prompt: bool = False


TASKS = {
    "stream": Task("sketch_to_psi", "sketch", "psi", "stream", StreamFunctionAutoencoderKL, SketchToStreamPipeline),
    "first_frame": Task(
        "masked_sketch_to_frame",
        "masked_sketch",
        "first_frame",
        "first_frame",
        AutoencoderKL,
        SketchToFirstFramePipeline,
        uses_prompt=True,
    ),
}


def add_sketch_ldm_args(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The common training flags and those both sketch stages take; returns the group for the script's own."""
    add_common_args(parser)
    group = parser.add_argument_group("sketch LDM")
    group.add_argument("--vae", type=str, default=None, help="Target autoencoder folder (train_autoencoder final/).")
    group.add_argument("--cond_vae", type=str, default=None, help="Condition autoencoder folder (sketch / masked).")
    group.add_argument(
        "--prediction_type", type=str, default=None, choices=["epsilon", "v_prediction"], help="[the preset's]"
    )
    group.add_argument(
        "--cache_latents",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Encode the train split once with the frozen autoencoders (RAM: 3 latents per sample).",
    )
    group.add_argument(
        "--sampling_guidance_scale",
        type=float,
        default=None,
        help="The classifier-free guidance the saved pipeline samples with by default (recorded as its "
        "`sampling_guidance_scale` in model_index.json) [1 = none].",
    )
    group.add_argument(
        "--validation_guidance_scale",
        type=float,
        default=None,
        help="Guidance of validation samples [default: --sampling_guidance_scale].",
    )
    group.add_argument("--num_validation_samples", type=int, default=16, help="Validation sketches sampled.")
    group.add_argument(
        "--validation_inference_steps",
        type=int,
        default=None,
        help="Denoising steps per validation sample [the recorded sampling steps if any, else 25].",
    )
    group.add_argument("--num_validation_images", type=int, default=4, help="Samples saved as images per validation.")
    group.add_argument(
        "--init_pipeline",
        type=str,
        default=None,
        help="Continue a trained stage: start from this stage folder's U-Net (and first_frame: text encoder) with a "
        "fresh schedule; its autoencoders must be --vae / --cond_vae [a new U-Net].",
    )
    parser.set_defaults(
        train_batch_size=32, learning_rate=1e-3, max_train_steps=5000, checkpointing_steps=500, validation_steps=1000
    )
    return group


def add_dropout_arg(group: argparse._ArgumentGroup, flag: str, default: float, dropped: str, guidance: str) -> None:
    """`flag`: the probability of training on `dropped` instead of the sample's own condition, the unconditional
    model that `guidance` (a recorded `--sampling_guidance_scale` > 1) samples against."""
    group.add_argument(
        flag,
        type=float,
        default=default,
        help=f"Probability of training on {dropped} instead ({guidance}) [{default:g}]; --sampling_guidance_scale "
        "> 1 needs it > 0.",
    )


def check_dropout(value: float, flag: str) -> None:
    """A dropout probability is in [0, 1): some samples keep their condition."""
    if not 0.0 <= value < 1.0:
        raise ValueError(f"{flag}: expected 0 <= p < 1, got {value}")


def drop_rows(values: torch.Tensor, dropped: torch.Tensor, p: float) -> torch.Tensor:
    """Each row of `values` replaced by `dropped` (one row, broadcast) with probability p, drawn from the global
    RNG (restored on resume): the unconditional model of classifier-free guidance."""
    if p <= 0:
        return values
    drop = torch.rand(values.shape[0]) < p
    keep_shape = (-1,) + (1,) * (values.ndim - 1)
    return torch.where(drop.view(keep_shape).to(values.device), dropped.to(values), values)


def unet_ema(unet: UNet2DModel, args: argparse.Namespace) -> EMAModel | None:
    """`--use_ema`: an EMA of the U-Net that saves as a `UNet2DModel` folder (the checkpoint hooks'), else None."""
    if not args.use_ema:
        return None
    return EMAModel(unet.parameters(), decay=args.ema_decay, model_cls=UNet2DModel, model_config=unet.config)


def resolve_sampling_args(args: argparse.Namespace, sampling_num_inference_steps: int | None = None) -> None:
    """Check the guidance and step flags; fill the validation defaults from the sampling ones (in place)."""
    for name in ("sampling_guidance_scale", "validation_guidance_scale"):
        value = getattr(args, name)
        if value is not None:
            check_guidance_scale(value, f"--{name}")
    if args.validation_inference_steps is None:
        args.validation_inference_steps = sampling_num_inference_steps or 25
    check_num_inference_steps(args.validation_inference_steps, "--validation_inference_steps")
    args.sampling_guidance_scale = 1.0 if args.sampling_guidance_scale is None else args.sampling_guidance_scale
    if args.validation_guidance_scale is None:
        args.validation_guidance_scale = args.sampling_guidance_scale


def load_autoencoders(args: argparse.Namespace, device: torch.device) -> tuple[AutoencoderKL, AutoencoderKL]:
    """The frozen target and condition autoencoders on `device`; the stream task needs a
    StreamFunctionAutoencoderKL target."""
    task = TASKS[args.task]
    for flag in ("vae", "cond_vae"):
        if not os.path.isfile(os.path.join(getattr(args, flag), "config.json")):
            raise ValueError(f"--{flag}: expected an autoencoder save_pretrained folder, got {getattr(args, flag)!r}")
    class_name = AutoencoderKL.load_config(args.vae).get("_class_name")
    if args.task == "stream" and class_name != StreamFunctionAutoencoderKL.__name__:
        raise ValueError(
            f"--vae: expected a StreamFunctionAutoencoderKL folder (train_autoencoder --target psi), got {class_name}"
        )
    vae = task.vae_cls.from_pretrained(args.vae)
    cond_vae = AutoencoderKL.from_pretrained(args.cond_vae)
    freeze((vae, cond_vae), device)
    return vae, cond_vae


LATENT_SPACE_KEYS = ("encoder.", "quant_conv.")  # what fixes an autoencoder's latents (a decoder may be fine-tuned)


def same_latent_space(a: AutoencoderKL, b: AutoencoderKL) -> bool:
    """The two autoencoders encode alike: equal encoder and quant conv weights, equal latent scale and shift."""
    sa = {k: v for k, v in a.state_dict().items() if k.startswith(LATENT_SPACE_KEYS)}
    sb = {k: v for k, v in b.state_dict().items() if k.startswith(LATENT_SPACE_KEYS)}
    scale = all(a.config.get(k) == b.config.get(k) for k in ("scaling_factor", "shift_factor"))
    return scale and sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k].to(sa[k].device)) for k in sa)


def load_init_stage(args: argparse.Namespace, vae: AutoencoderKL, cond_vae: AutoencoderKL, unet_config: dict):
    """`--init_pipeline`: the trained stage to continue, checked against this run's autoencoders and U-Net."""
    task = TASKS[args.task]
    folder = args.init_pipeline
    if not os.path.isfile(os.path.join(folder, "model_index.json")):
        raise ValueError(f"--init_pipeline: expected a {task.pipeline_cls.__name__} folder, got {folder!r}")
    name = task.pipeline_cls.load_config(folder).get("_class_name")
    if name != task.pipeline_cls.__name__:
        raise ValueError(
            f"--init_pipeline: expected a {task.pipeline_cls.__name__} folder (--task {args.task}), got {name}"
        )
    init = task.pipeline_cls.from_pretrained(folder)
    for flag, mine, theirs in (("vae", vae, init.vae), ("cond_vae", cond_vae, init.cond_vae)):
        if not same_latent_space(mine, theirs):
            raise ValueError(
                f"--init_pipeline: expected the stage trained on --{flag} {getattr(args, flag)!r}'s latent space "
                "(its encoder and latent scale; a fine-tuned decoder is fine), got another"
            )
    differ = {
        k: (v, init.unet.config.get(k)) for k, v in unet_config.items() if _plain(init.unet.config.get(k)) != _plain(v)
    }
    if differ:
        raise ValueError(f"--init_pipeline: expected a U-Net of the preset's architecture, got differences {differ}")
    return init


def _plain(value):
    return list(value) if isinstance(value, (list, tuple)) else value


def stage_preset(args: argparse.Namespace) -> dict:
    """The preset's entries of this task's stage (`cond_vae`, `vae`, `unet`, `scheduler`)."""
    return presets.stage_config(TASKS[args.task].stage, presets.resolve_config(args.model_preset))


def inference_scheduler(args: argparse.Namespace):
    """The preset's scheduler of this stage (DDIM), with --prediction_type if given."""
    config = dict(stage_preset(args)["scheduler"])
    if args.prediction_type is not None:
        config["prediction_type"] = args.prediction_type
    return build_scheduler(config)


def build_unet(
    args: argparse.Namespace, vae: AutoencoderKL, cond_vae: AutoencoderKL, height: int
) -> tuple[UNet2DModel, DiffusionPipeline | None]:
    """The stage's U-Net (the preset's architecture, seeded by --seed; `height`: the data's, which sets the saved
    pipeline's default size) and the --init_pipeline stage whose U-Net weights it took (None without one)."""
    unet_config = {
        "in_channels": vae.config.latent_channels + cond_vae.config.latent_channels,
        "out_channels": vae.config.latent_channels,
        **stage_preset(args)["unet"],
    }
    factor = 2 ** (len(vae.config.block_out_channels) - 1)
    unet_config["sample_size"] = height // factor  # the saved pipeline's default size
    torch.manual_seed(args.seed)
    unet = UNet2DModel(**unet_config)
    init = None
    if args.init_pipeline:
        init = load_init_stage(args, vae, cond_vae, unet_config)
        unet.load_state_dict(init.unet.state_dict())
    return unet, init


def build_pipeline(
    args: argparse.Namespace, vae: AutoencoderKL, cond_vae: AutoencoderKL, unet: UNet2DModel, **text_components
) -> SketchToStreamPipeline | SketchToFirstFramePipeline:
    """The stage pipeline around the trained U-Net (validation, and final/) with the sampling defaults it records;
    `text_components`: the first frame's `text_encoder` and `tokenizer`."""
    recorded = {own: getattr(args, own) for own in STAGE_SAMPLING_DEFAULTS[args.task].values()}  # the same flags
    pipe = TASKS[args.task].pipeline_cls(
        cond_vae=cond_vae, vae=vae, unet=unet, scheduler=inference_scheduler(args), **text_components, **recorded
    )
    pipe.set_progress_bar_config(disable=True)
    return pipe


@contextlib.contextmanager
def eval_mode(*models: torch.nn.Module | None) -> Iterator[None]:
    """Inside: the given models that were training are in eval mode; afterwards in training mode again."""
    trained = [m for m in models if m is not None and m.training]
    for model in trained:
        model.eval()
    try:
        yield
    finally:
        for model in trained:
            model.train()


@torch.no_grad()
def sample_validation(pipe: DiffusionPipeline, cond: torch.Tensor, args: argparse.Namespace, **call_kwargs: Any):
    """The stage pipeline on validation conditions (B, 1, H, W) at their size: --validation_inference_steps,
    --validation_guidance_scale, --seed's noise, "pt" output."""
    height, width = cond.shape[-2:]
    return pipe(
        list(cond),
        height=height,
        width=width,
        num_inference_steps=args.validation_inference_steps,
        guidance_scale=args.validation_guidance_scale,
        generator=torch.Generator(device="cpu").manual_seed(args.seed),
        output_type="pt",
        **call_kwargs,
    )


def validation_images(cond: torch.Tensor, shown: list[torch.Tensor], n: int) -> dict[str, torch.Tensor]:
    """Up to `n` rows condition | truth | sample(s), each image (C, H, W) in [0, 1], side by side."""
    images = {}
    for i in range(min(n, len(cond))):
        row = [cond[i].expand(shown[0].shape[1], -1, -1)] + [s[i] for s in shown]
        images[f"sample_{i}"] = torch.cat(row, dim=-1)
    return images
