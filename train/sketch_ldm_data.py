"""The sketch stages' training data: (condition, target[, prompt ids]) pairs, their latents, validation samples.

`train_stream_ldm` (sketch -> ψ) and `train_first_frame_ldm` (masked sketch + prompt -> first frame) read one
dataset task each (`sketch_ldm_stage.TASKS`); with `--cache_latents` (default) a split is encoded once by the
frozen autoencoders: the target's posterior moments (a fresh sample every step) and the condition's mode.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from diffusers import AutoencoderKL
from torch.utils.data import DataLoader, Dataset, TensorDataset
from transformers import CLIPTokenizer

from smoke_video.pipelines.latents import encode_sketch_condition, scale_latents
from smoke_video.pipelines.pipeline_sketch_to_first_frame import tokenize_prompts
from smoke_video.pipelines.sketch_input import MIN_STROKE_CONTRAST
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.recolour import RecolouredDataset
from smoke_video.train.objectives import latent_weights
from smoke_video.train.sketch_ldm_stage import TASKS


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
    cond_latents = encode_sketch_condition(cond_vae, cond, cond.device)
    return posterior.mean, posterior.std, cond_latents


PixelWeights = Callable[[torch.Tensor], torch.Tensor]  # target pixels (B, C, H, W) -> loss weights (B, 1, H, W)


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
