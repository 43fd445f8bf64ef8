"""Train a condition-concatenated latent diffusion U-Net: sketch -> ψ, or masked sketch -> first frame.

    accelerate launch train/train_sketch_ldm.py --task stream --vae OUT/psi_vae/final --cond_vae OUT/sketch_vae/final \
        --data DATA --output_dir OUT/stream_ldm

Dissertation Sec. 6.1.2, 7.1.4, Fig. 7.6: the frozen condition autoencoder encodes the sketch (posterior mode,
as `SketchConditionedLDMPipeline.encode_condition` does), the frozen target autoencoder encodes ψ / psi_scale
or the first frame (a posterior sample), both latents are scaled with the autoencoders' measured
`shift_factor` / `scaling_factor`, and a `UNet2DModel` (the preset's `psi_unet` / `frame_unet`) learns the DDPM
objective (`objectives.conditional_ldm_loss`; ε by default, `--prediction_type v_prediction` changes it and is
saved with the scheduler). The first-frame task also reads each sample's prompt: the stage's own small CLIP text
encoder (`frame_text_encoder` of the preset, random) gives the projected pooled embedding that the U-Net adds to
its time embedding (see `pipeline_sketch_ldm`); it trains jointly with the U-Net unless `--freeze_text_encoder`,
and `--prompt_dropout` (default 0.1) replaces prompts by the empty one so that classifier-free guidance works.
`--prediction_type v_prediction` learns the prompt faster: what it decides (colour, background) is fixed at high t,
where the ε loss hardly weighs the clean frame (ᾱ/(1-ᾱ), the issue-10 finding for ψ); in a 2-prompt overfit
(tests/train/test_first_frame_follows_the_prompt.py) ε left both prompts' samples the same colour after 60-150
steps, v-prediction separated them within 100. (On the cpu data, 10k ε steps already follow the background.)
`--recolour_copies K` (first_frame) adds K recoloured versions of every training pair (`sim.recolour`: the same
smoke in other named colours over other named backgrounds, composited as the renderer does, the prompt's colour and
background words rewritten), so that every colour x background pair of the prompt vocabulary is trained on, not only
the ones the scenes drew; they are encoded with the rest when latents are cached. Validation stays on real pairs.
`--condition_dropout p` (stream) trains on the blank sketch's latent instead of the sketch's with probability p,
so that the saved pipeline can sample with sketch guidance (`SketchToStreamPipeline`, guidance_scale > 1: follow
the strokes more closely than the plain conditional sample); `--sampling_guidance_scale` records its default.
Validation samples the stage pipeline on validation sketches:
  stream       ψ Pearson and whole-field velocity cosine against the true ψ (and "another clip's ψ" baseline)
  first_frame  PSNR against the true first frame (and against another clip's frame); the mean-colour error
               |mean RGB(sample) - mean RGB(truth)| with the sample's own prompt and, as the prompt-following
               check, with another clip's prompt (same sketch, same noise)
final/ = `SketchToStreamPipeline` / `SketchToFirstFramePipeline` save_pretrained folder (the trained U-Net - and
text encoder and tokenizer for the first frame - the two autoencoders, the preset's DDIM scheduler), loadable by
that class and by `SmokeVideoPipeline.from_config({"pretrained": {"stream" | "first_frame": final}})`.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from accelerate.utils import set_seed
from diffusers import AutoencoderKL, DDPMScheduler, UNet2DModel
from diffusers.training_utils import EMAModel
from torch.utils.data import DataLoader, Dataset, TensorDataset
from tqdm.auto import tqdm
from transformers import CLIPTokenizer

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import build_first_frame_text_encoder, build_scheduler
from smoke_video.pipelines.latents import scale_latents
from smoke_video.pipelines.pipeline_sketch_ldm import (
    SketchToFirstFramePipeline,
    SketchToStreamPipeline,
    check_guidance_scale,
    check_num_inference_steps,
    pooled_prompt_embeds,
    tokenize_prompts,
)
from smoke_video.pipelines.sketch_input import MIN_STROKE_CONTRAST
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.recolour import RecolouredDataset
from smoke_video.train import checkpointing as ckpt
from smoke_video.train import metrics
from smoke_video.train.args import add_common_args, parse_with_config, save_resolved_config
from smoke_video.train.objectives import (
    check_smoke_weight,
    conditional_ldm_loss,
    latent_weights,
    smoke_pixel_weights,
)
from smoke_video.train.runtime import (
    ema_weights,
    make_accelerator,
    make_dataloader,
    make_lr_scheduler,
    make_optimizer,
    num_epochs,
    resume_position,
)
from smoke_video.train.validation import (
    TRAIN_LOG,
    VALIDATION_LOG,
    JsonlLog,
    isolated_rng,
    record_validation,
    start_trackers,
)


@dataclass(frozen=True)
class Task:
    """One `--task`: reader kind, condition and target fields, preset keys, target autoencoder and pipeline classes."""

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


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Train the sketch -> ψ or masked sketch -> first frame LDM.")
    add_common_args(parser)
    group = parser.add_argument_group("sketch LDM")
    group.add_argument("--task", type=str, default=None, choices=sorted(TASKS))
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
        "--prompt_dropout",
        type=float,
        default=0.1,
        help="first_frame: probability of training on the empty prompt instead (classifier-free guidance).",
    )
    group.add_argument(
        "--condition_dropout",
        type=float,
        default=0.0,
        help="stream: probability of training on the blank sketch instead (sketch guidance, "
        "`SketchToStreamPipeline`'s guidance_scale) [0: never].",
    )
    group.add_argument(
        "--freeze_text_encoder",
        action="store_true",
        help="first_frame: keep the stage's (random) text encoder fixed instead of training it with the U-Net.",
    )
    group.add_argument(
        "--recolour_copies",
        type=int,
        default=0,
        help="first_frame: add this many recoloured versions of every training pair (sim/recolour.py: other named "
        "smoke colours and backgrounds, the prompt rewritten to match) [0: the pairs as stored].",
    )
    group.add_argument(
        "--sampling_guidance_scale",
        type=float,
        default=None,
        help="The classifier-free guidance the saved pipeline samples with by default (recorded as its "
        "`sampling_guidance_scale` in model_index.json): first_frame the prompt's, needs --prompt_dropout > 0; stream "
        "the sketch's, needs --condition_dropout > 0 [1 = none].",
    )
    group.add_argument(
        "--validation_guidance_scale",
        type=float,
        default=None,
        help="Guidance of validation samples [default: --sampling_guidance_scale].",
    )
    group.add_argument("--num_validation_samples", type=int, default=16, help="Validation sketches sampled.")
    group.add_argument(
        "--sampling_num_inference_steps",
        type=int,
        default=None,
        help="first_frame: the denoising steps the saved pipeline samples with by default (recorded as its "
        "`sampling_num_inference_steps`) [none recorded: the pipeline's 50].",
    )
    group.add_argument(
        "--validation_inference_steps",
        type=int,
        default=None,
        help="Denoising steps per validation sample [--sampling_num_inference_steps if given, else 25].",
    )
    group.add_argument("--num_validation_images", type=int, default=4, help="Samples saved as images per validation.")
    group.add_argument(
        "--smoke_weight",
        type=float,
        default=0.0,
        help="first_frame: weight each latent's loss by 1 + this x the RGB distance of its pixels from the frame's "
        "background (train_autoencoder's rule, averaged over the pixels a latent covers): the smoke, a few %% of "
        "the frame, then counts [0: plain MSE].",
    )
    group.add_argument(
        "--smoke_weight_full_at",
        type=float,
        default=None,
        help="first_frame: the RGB distance at which a pixel gets the whole --smoke_weight (thin smoke weighs as "
        "much as thick) [none: in proportion to the distance].",
    )
    group.add_argument(
        "--init_pipeline",
        type=str,
        default=None,
        help="Continue a trained stage: start from this stage folder's U-Net (and first_frame: text encoder) with a "
        "fresh schedule; its autoencoders must be --vae / --cond_vae [a new U-Net]. A new --seed draws new "
        "recoloured looks.",
    )
    parser.set_defaults(
        train_batch_size=32, learning_rate=1e-3, max_train_steps=5000, checkpointing_steps=500, validation_steps=1000
    )
    args = parse_with_config(parser, argv, required=("data", "output_dir", "task", "vae", "cond_vae"))
    for name in ("sampling_guidance_scale", "validation_guidance_scale"):
        value = getattr(args, name)
        if value is not None:
            check_guidance_scale(value, f"--{name}")
            if value > 1.0 and args.task == "stream" and args.condition_dropout <= 0.0:
                raise ValueError(
                    f"--{name}: expected --condition_dropout > 0 for sketch guidance > 1 (the U-Net must also learn "
                    f"the blank sketch), got {value} with --condition_dropout {args.condition_dropout}"
                )
    if args.sampling_num_inference_steps is not None and args.task != "first_frame":
        raise ValueError(
            f"--sampling_num_inference_steps: expected --task first_frame (the stage that records it), got {args.task!r}"
        )
    check_num_inference_steps(args.sampling_num_inference_steps, "--sampling_num_inference_steps")
    if args.validation_inference_steps is None:
        args.validation_inference_steps = args.sampling_num_inference_steps or 25
    check_num_inference_steps(args.validation_inference_steps, "--validation_inference_steps")
    args.sampling_guidance_scale = 1.0 if args.sampling_guidance_scale is None else args.sampling_guidance_scale
    if args.validation_guidance_scale is None:
        args.validation_guidance_scale = args.sampling_guidance_scale
    if args.recolour_copies < 0:
        raise ValueError(f"--recolour_copies: expected >= 0, got {args.recolour_copies}")
    if args.recolour_copies > 0 and args.task != "first_frame":
        raise ValueError(f"--recolour_copies: expected --task first_frame (rendered frames), got {args.task!r}")
    if args.smoke_weight < 0.0 or (args.smoke_weight > 0.0 and args.task != "first_frame"):
        raise ValueError(f"--smoke_weight: expected >= 0 and --task first_frame (RGB frames), got {args.smoke_weight}")
    check_smoke_weight(args.smoke_weight, args.smoke_weight_full_at)
    if not 0.0 <= args.prompt_dropout < 1.0:
        raise ValueError(f"--prompt_dropout: expected 0 <= p < 1, got {args.prompt_dropout}")
    if not 0.0 <= args.condition_dropout < 1.0:
        raise ValueError(f"--condition_dropout: expected 0 <= p < 1, got {args.condition_dropout}")
    if args.condition_dropout > 0.0 and args.task != "stream":
        raise ValueError(
            f"--condition_dropout: expected --task stream (the stage with sketch guidance), got {args.task!r}"
        )
    return args


def load_autoencoders(args: argparse.Namespace) -> tuple[AutoencoderKL, AutoencoderKL]:
    """The frozen target and condition autoencoders; the stream task needs a StreamFunctionAutoencoderKL target."""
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
    for model in (vae, cond_vae):
        model.requires_grad_(False)
        model.eval()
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


def target_pixels(vae: AutoencoderKL, task: str, x: torch.Tensor) -> torch.Tensor:
    """A sample's target as the autoencoder's input: ψ / psi_scale, or the first frame in [-1, 1]."""
    return vae.normalize_psi(x) if task == "stream" else x


class SketchPairs(Dataset):
    """(condition in [0, 1] (1, H, W), target (C, H, W) in the target autoencoder's input scale) of one split,
    and the prompt's token ids (L,) when a tokenizer is given (the first-frame task)."""

    def __init__(
        self,
        root: str,
        task: str,
        split: str,
        vae: AutoencoderKL,
        tokenizer: CLIPTokenizer | None = None,
        recolour_copies: int = 0,
        seed: int = 0,
    ) -> None:
        self.samples = SmokeDataset(root, TASKS[task].kind, split)
        if recolour_copies:  # `RecolouredDataset`: the pairs, then `recolour_copies` recoloured versions of each
            self.samples = RecolouredDataset(self.samples, recolour_copies, seed)
        self.task, self.vae, self.tokenizer = task, vae, tokenizer

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, ...]:
        sample = self.samples[index]
        spec = TASKS[self.task]
        pair = (sample[spec.cond_field], target_pixels(self.vae, self.task, sample[spec.target_field]))
        if self.tokenizer is None:
            return pair
        return (*pair, tokenize_prompts(self.tokenizer, [sample["prompt"]])[0])


@torch.no_grad()
def encode_pair(
    vae: AutoencoderKL, cond_vae: AutoencoderKL, cond: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw pair -> (target posterior mean, std, scaled condition latent (its mode)), unscaled target moments."""
    posterior = vae.encode(target.to(vae.dtype)).latent_dist
    cond_latents = scale_latents(cond_vae, cond_vae.encode((cond * 2.0 - 1.0).to(cond_vae.dtype)).latent_dist.mode())
    return posterior.mean, posterior.std, cond_latents


PixelWeights = Callable[[torch.Tensor], torch.Tensor]  # target pixels (B, C, H, W) -> loss weights (B, 1, H, W)


def loss_weight_fn(args: argparse.Namespace) -> PixelWeights | None:
    """`--smoke_weight`: the first frame's per-pixel loss weights (`objectives.smoke_pixel_weights`), else None."""
    if args.smoke_weight <= 0.0:
        return None
    return lambda target: smoke_pixel_weights(target, args.smoke_weight, args.smoke_weight_full_at)


@torch.no_grad()
def cache_latents(
    dataset: Dataset,
    vae: AutoencoderKL,
    cond_vae: AutoencoderKL,
    device: torch.device,
    pixel_weights: PixelWeights | None = None,
) -> TensorDataset:
    """Encode a split once: (target mean, target std, scaled condition latent[, latent loss weights][, prompt token
    ids]) per sample."""
    parts: list[tuple[torch.Tensor, ...]] = []
    for cond, target, *extra in DataLoader(dataset, batch_size=64, shuffle=False):
        encoded = encode_pair(vae, cond_vae, cond.to(device), target.to(device))
        weights = () if pixel_weights is None else (latent_weights(pixel_weights(target), encoded[0].shape[-2:]),)
        parts.append(tuple(t.cpu() for t in (*encoded, *weights, *extra)))
    return TensorDataset(*(torch.cat(column) for column in zip(*parts)))


def training_latents(
    batch, vae: AutoencoderKL, cond_vae: AutoencoderKL, cached: bool, pixel_weights: PixelWeights | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, list[torch.Tensor]]:
    """A batch -> (scaled target latents z ~ q(z | x), scaled condition latents, latent loss weights (None without
    `pixel_weights`), the rest: prompt token ids)."""
    weights = None
    if cached:
        mean, std, cond_latents, *extra = batch
        if pixel_weights is not None:
            weights, *extra = extra
    else:
        cond, target, *extra = batch
        mean, std, cond_latents = encode_pair(vae, cond_vae, cond, target)
        if pixel_weights is not None:
            weights = latent_weights(pixel_weights(target), mean.shape[-2:])
    z = mean + std * torch.randn_like(mean)  # the reparameterised posterior sample, from the global RNG
    return scale_latents(vae, z), cond_latents, weights, extra


@torch.no_grad()
def blank_condition_latent(cond_vae: AutoencoderKL, height: int, width: int, device: torch.device) -> torch.Tensor:
    """(1, Cc, h, w): the condition latent of the blank sketch, encoded as `encode_condition` encodes a sketch."""
    pixels = torch.full((1, 1, height, width), -1.0, device=device, dtype=cond_vae.dtype)  # no strokes, in [-1, 1]
    return scale_latents(cond_vae, cond_vae.encode(pixels).latent_dist.mode())


def drop_conditions(cond_latents: torch.Tensor, blank: torch.Tensor, p: float) -> torch.Tensor:
    """Each row replaced by the blank sketch's latent with probability p (global RNG): the unconditional model."""
    if p <= 0:
        return cond_latents
    drop = torch.rand(cond_latents.shape[0]) < p
    return torch.where(drop.view(-1, 1, 1, 1).to(cond_latents.device), blank.to(cond_latents), cond_latents)


def drop_prompts(input_ids: torch.Tensor, empty_ids: torch.Tensor, p: float) -> torch.Tensor:
    """Each row replaced by the empty prompt's ids with probability p (global RNG): the unconditional model."""
    if p <= 0:
        return input_ids
    drop = torch.rand(input_ids.shape[0]) < p
    return torch.where(drop[:, None].to(input_ids.device), empty_ids.to(input_ids.device), input_ids)


def validation_samples(root: str, task: str, n: int) -> dict[str, torch.Tensor]:
    """Up to `n` validation samples with a non-empty condition, spread evenly over the split."""
    samples = SmokeDataset(root, TASKS[task].kind, "val")
    spec = TASKS[task]
    keep = []
    for i in np.linspace(0, len(samples) - 1, num=min(len(samples), 4 * n)).round().astype(int):
        sample = samples[int(i)]
        if float(sample[spec.cond_field].max()) > MIN_STROKE_CONTRAST:  # empty masked sketches cannot be sampled
            keep.append(sample)
        if len(keep) == n:
            break
    if not keep:
        raise ValueError(f"--data: expected validation samples with non-empty {spec.cond_field}, got none")
    stacked = {key: torch.stack([s[key] for s in keep]) for key in (spec.cond_field, spec.target_field)}
    stacked["other_clip"] = other_clip_indices([s["scene"] for s in keep])
    stacked["prompt"] = [s["prompt"] for s in keep]
    return stacked


def other_clip_indices(scenes: list[str]) -> torch.Tensor | None:
    """For each sample, the next one (cyclically) of another scene; None if all come from one scene."""
    if len(set(scenes)) < 2:
        return None
    n = len(scenes)
    return torch.tensor([next(j % n for j in range(i + 1, i + n) if scenes[j % n] != scenes[i]) for i in range(n)])


def stage_preset(args: argparse.Namespace) -> dict:
    """The preset's entries of this task's stage (`cond_vae`, `vae`, `unet`, `scheduler`)."""
    return presets.stage_config(TASKS[args.task].stage, presets.resolve_config(args.model_preset))


def inference_scheduler(args: argparse.Namespace):
    """The preset's scheduler of this stage (DDIM), with --prediction_type if given."""
    config = dict(stage_preset(args)["scheduler"])
    if args.prediction_type is not None:
        config["prediction_type"] = args.prediction_type
    return build_scheduler(config)


def build_pipeline(args: argparse.Namespace, vae: AutoencoderKL, cond_vae: AutoencoderKL, unet: UNet2DModel, **text):
    """The stage pipeline around the trained U-Net (validation, and final/); `text`: the first frame's
    `text_encoder` and `tokenizer`."""
    scheduler = inference_scheduler(args)
    text = {**text, "sampling_guidance_scale": args.sampling_guidance_scale}
    if args.task == "first_frame":
        text["sampling_num_inference_steps"] = args.sampling_num_inference_steps
    pipe = TASKS[args.task].pipeline_cls(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler, **text)
    pipe.set_progress_bar_config(disable=True)
    return pipe


@torch.no_grad()
def log_validation(pipe, samples: dict, args: argparse.Namespace) -> tuple[dict, dict]:
    """Sample the stage pipeline on the validation conditions; metrics against the truth, and a few images."""
    task = TASKS[args.task]
    cond, truth = samples[task.cond_field], samples[task.target_field]
    trained = [m for m in (pipe.unet, getattr(pipe, "text_encoder", None)) if m is not None and m.training]
    for model in trained:
        model.eval()
    height, width = cond.shape[-2:]

    def sample(prompts: list[str] | None):
        text = {"guidance_scale": args.validation_guidance_scale}
        if prompts is not None:
            text["prompt"] = prompts
        return pipe(
            list(cond),
            height=height,
            width=width,
            num_inference_steps=args.validation_inference_steps,
            generator=torch.Generator(device="cpu").manual_seed(args.seed),
            output_type="pt",
            **text,
        )

    out = sample(samples["prompt"] if task.uses_prompt else None)
    # The prompt-following check: the same sketches and noise with another clip's prompt.
    swapped = None
    if task.uses_prompt and samples["other_clip"] is not None:
        swapped = sample([samples["prompt"][int(j)] for j in samples["other_clip"]]).images.float().cpu()
    for model in trained:
        model.train()
    # Another scene's truth scored the same way: what a model that ignores the condition could reach.
    other = None if samples["other_clip"] is None else truth[samples["other_clip"]]
    if args.task == "stream":
        psi = out.psi.float()
        values = {
            "psi_pearson": float(metrics.pearson(psi, truth).mean()),
            "velocity_cosine": float(metrics.velocity_cosine(psi, truth).mean()),
        }
        if other is not None:
            values["psi_pearson_other_clip"] = float(metrics.pearson(other, truth).mean())
            values["velocity_cosine_other_clip"] = float(metrics.velocity_cosine(other, truth).mean())
        scale = truth.flatten(1).abs().amax(1).clamp_min(1e-12).view(-1, 1, 1, 1)
        shown = [((truth / scale + 1) / 2).clamp(0, 1), ((psi / scale + 1) / 2).clamp(0, 1)]  # ψ, ψ̂ on ψ's scale
    else:
        frames = out.images.float().cpu()
        true = (truth + 1) / 2
        values = {"psnr": float(metrics.psnr(frames, true).mean())}
        values["mean_colour_error"] = float(mean_colour_error(frames, true).mean())
        if other is not None:
            values["psnr_other_clip"] = float(metrics.psnr((other + 1) / 2, true).mean())
            values["mean_colour_error_other_clip"] = float(mean_colour_error((other + 1) / 2, true).mean())
        if swapped is not None:
            values["mean_colour_error_other_prompt"] = float(mean_colour_error(swapped, true).mean())
        shown = [true, frames] + ([] if swapped is None else [swapped])
    images = {}
    for i in range(min(args.num_validation_images, len(cond))):
        row = [cond[i].expand(shown[0].shape[1], -1, -1)] + [s[i] for s in shown]  # condition | truth | sample
        images[f"sample_{i}"] = torch.cat(row, dim=-1)
    return values, images


def mean_colour_error(images: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Per sample, the L2 distance of the two images' mean RGB (both (B, 3, H, W) in [0, 1]): (B,)."""
    return (images.float().mean(dim=(2, 3)) - truth.float().mean(dim=(2, 3))).norm(dim=1)


def main(args: argparse.Namespace) -> None:
    accelerator = make_accelerator(args)
    set_seed(args.seed)
    start = time.perf_counter()
    task = TASKS[args.task]

    # 1. Frozen autoencoders, the first frame's text encoder, data (cached latents by default), the U-Net
    vae, cond_vae = load_autoencoders(args)
    vae.to(accelerator.device)
    cond_vae.to(accelerator.device)
    text_encoder, tokenizer = None, None
    if task.uses_prompt:
        text_encoder, tokenizer = build_first_frame_text_encoder(args.model_preset, args.seed)
    train_text = text_encoder is not None and not args.freeze_text_encoder
    if text_encoder is not None:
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
    blank = blank_condition_latent(
        cond_vae, pairs.samples.config.height, pairs.samples.config.width, accelerator.device
    )  # the dropped sketch (--condition_dropout)
    train_dataloader = make_dataloader(train_dataset, args)
    unet_config = {
        "in_channels": vae.config.latent_channels + cond_vae.config.latent_channels,
        "out_channels": vae.config.latent_channels,
        **stage_preset(args)["unet"],
    }
    factor = 2 ** (len(vae.config.block_out_channels) - 1)
    unet_config["sample_size"] = pairs.samples.config.height // factor  # the saved pipeline's default size
    torch.manual_seed(args.seed)
    unet = UNet2DModel(**unet_config)
    if args.init_pipeline:
        init = load_init_stage(args, vae, cond_vae, unet_config)
        unet.load_state_dict(init.unet.state_dict())
        if text_encoder is not None:
            text_encoder.load_state_dict(init.text_encoder.state_dict())
        del init
    unet.train()
    noise_scheduler = DDPMScheduler.from_config(inference_scheduler(args).config)  # same betas and target

    # 2. EMA, optimizer, schedule, hooks
    ema = (
        EMAModel(unet.parameters(), decay=args.ema_decay, model_cls=UNet2DModel, model_config=unet.config)
        if args.use_ema
        else None
    )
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
    optimizer = make_optimizer(parameters, args)
    lr_scheduler = make_lr_scheduler(optimizer, args, accelerator)
    unet, optimizer, train_dataloader, lr_scheduler = accelerator.prepare(
        unet, optimizer, train_dataloader, lr_scheduler
    )
    trained_models = [unet]
    if train_text:
        text_encoder = accelerator.prepare(text_encoder)
        trained_models.append(text_encoder)
    if ema is not None:
        ema.to(accelerator.device)
    if text_ema is not None:
        text_ema.to(accelerator.device)

    # 3. Resume
    checkpoint = ckpt.find_checkpoint(args.output_dir, args.resume_from_checkpoint)
    state = ckpt.load_checkpoint(accelerator, checkpoint) if checkpoint else None
    global_step, first_epoch, resume_batches = resume_position(state)
    wall_before = float(state.get("wall_seconds", 0.0)) if state else 0.0
    start_trackers(accelerator, args, "train_sketch_ldm")
    if accelerator.is_main_process:
        save_resolved_config(args, "train_sketch_ldm.py", resumed_from=str(checkpoint))
    keep = global_step if state else None
    train_log = JsonlLog(os.path.join(args.output_dir, TRAIN_LOG), keep, accelerator.is_main_process)
    val_log = JsonlLog(os.path.join(args.output_dir, VALIDATION_LOG), keep, accelerator.is_main_process)
    unwrapped = accelerator.unwrap_model(unet)
    text = (
        {}
        if text_encoder is None
        else {"text_encoder": accelerator.unwrap_model(text_encoder), "tokenizer": tokenizer}
    )
    text_parameters = list(text["text_encoder"].parameters()) if text_ema is not None else []
    pipe = build_pipeline(args, vae, cond_vae, unwrapped, **text)

    def validate(step: int) -> dict:
        with isolated_rng(accelerator.device):
            values, images = log_validation(pipe, val_samples, args)
        return record_validation(accelerator, val_log, args.output_dir, step, values, images)

    # 4. Train
    progress = tqdm(
        range(args.max_train_steps), initial=global_step, desc="steps", disable=not accelerator.is_local_main_process
    )
    step_loss = 0.0
    for epoch in range(first_epoch, num_epochs(args, len(train_dataloader))):
        if global_step >= args.max_train_steps:
            break
        train_dataloader.set_epoch(epoch)
        skip = resume_batches if epoch == first_epoch else 0
        active = accelerator.skip_first_batches(train_dataloader, skip) if skip else train_dataloader
        batch_in_epoch = skip
        for batch in active:
            with accelerator.accumulate(*trained_models):
                latents, cond_latents, weights, extra = training_latents(
                    batch, vae, cond_vae, args.cache_latents, pixel_weights
                )
                cond_latents = drop_conditions(cond_latents, blank, args.condition_dropout)
                class_labels = None
                if text_encoder is not None:  # the first frame: the (possibly dropped) prompt's embedding
                    input_ids = drop_prompts(extra[0], empty_ids, args.prompt_dropout)
                    with torch.set_grad_enabled(train_text):
                        class_labels = pooled_prompt_embeds(text_encoder, input_ids)
                loss = conditional_ldm_loss(
                    unet, noise_scheduler, latents, cond_latents, class_labels=class_labels, weights=weights
                )
                accelerator.backward(loss)
                if accelerator.sync_gradients and args.max_grad_norm > 0:
                    accelerator.clip_grad_norm_(parameters, args.max_grad_norm)
                optimizer.step()
                lr_scheduler.step()
                optimizer.zero_grad()
            step_loss += accelerator.gather(loss.detach().reshape(1)).mean().item() / args.gradient_accumulation_steps
            batch_in_epoch += 1
            if not accelerator.sync_gradients:
                continue
            global_step += 1
            if ema is not None:
                ema.step(unet.parameters())
            if text_ema is not None:
                text_ema.step(text_parameters)
            wall = wall_before + time.perf_counter() - start
            train_log.append(
                {"step": global_step, "loss": step_loss, "lr": lr_scheduler.get_last_lr()[0], "wall": wall}
            )
            progress.update(1)
            progress.set_postfix(loss=f"{step_loss:.4g}")
            step_loss = 0.0
            if global_step % args.checkpointing_steps == 0:
                position = {"epoch": epoch, "batch_in_epoch": batch_in_epoch, "wall_seconds": wall}
                ckpt.save_checkpoint(accelerator, args.output_dir, global_step, position, args.checkpoints_total_limit)
            if global_step % args.validation_steps == 0 and global_step < args.max_train_steps:
                if accelerator.is_main_process:
                    with ema_weights(ema, unwrapped.parameters()), ema_weights(text_ema, text_parameters):
                        validate(global_step)  # the weights final/ will get
            if global_step >= args.max_train_steps:
                break
    progress.close()

    # 5. Final: EMA weights, a last validation, the stage pipeline's folder (written last)
    accelerator.wait_for_everyone()
    if ema is not None:
        ema.copy_to(unwrapped.parameters())
    if text_ema is not None:
        text_ema.copy_to(text_parameters)
    final_metrics = validate(global_step) if accelerator.is_main_process else {}
    training = {
        "script": "train_sketch_ldm.py",
        "task": args.task,
        "args": dict(vars(args)),
        "steps": global_step,
        "wall_seconds": wall_before + time.perf_counter() - start,
        "final_metrics": final_metrics,
    }
    ckpt.save_final(accelerator, args.output_dir, pipe.save_pretrained, training)
    accelerator.end_training()


if __name__ == "__main__":
    main(parse_args())
