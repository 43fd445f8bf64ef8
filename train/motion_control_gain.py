"""Motion-control gain G: does the video model use its OMCM condition? (the go/no-go signal of its training)

    G = L(own condition) / L(another clip's condition),

L = the denoising error in ε units, E ||ε̂ − ε||², over validation windows, timesteps t ∈ {750, 850, 950} and
several noise seeds, with the *same* noise, timestep, text and first frame in numerator and denominator; only the
OMCM input differs. G = 1 means the condition is ignored (a zero-initialised OMCM gives exactly 1.0); G < 1 means
the model denoises its own clip better when it sees that clip's ψ. ε units: a v-prediction (or x0) model's output
is converted to ε̂ = √ᾱ v̂ + √(1−ᾱ) x_t first, so models of either parametrisation compare on one scale.

"Another clip" is a window of a different scene (`other_clip_index`; of another time when a split has only one
scene). Also reported: G per timestep and per seed (the spread says how far to trust one figure), and
`output_change` = ||ε̂_own − ε̂_other|| / ||ε̂_own|| (how much the condition moves the prediction at all), and

    gain_vs_off = L(own condition) / L(the OMCM off, motion_scale 0),

whether the right condition helps at all: G < 1 can also mean that a wrong condition *hurts* (the OMCM drawing
smoke where another clip's ψ image has it) while the right one adds nothing over no OMCM; gain_vs_off then stays
near 1. Only gain_vs_off < 1 says that the OMCM makes the model denoise its own clip better than it would without.

A U-Net with the ψ-advected first-frame guide (`first_frame_guide="advected"`) gets ψ two ways; "another clip's
ψ" then swaps both: the OMCM's image and the guide (the window's own first frame carried along the other ψ).
`omcm_gain` swaps the OMCM's image alone (the guide kept): what the OMCM adds beyond the guide.

Re-evaluate a saved `MotionControlVideoPipeline` folder with several seeds:

    python -m smoke_video.train.motion_control_gain --pipeline OUT/final --data DATA --sample_stride 4 \\
        --num_frames 8 --seeds 0 1 2 3 --max_windows 48
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from torch.utils.data import DataLoader, Subset

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines.latents import mixed_video_noise
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.video_guide import PhysicsGuideSettings
from smoke_video.threads import set_torch_threads
from smoke_video.train.video_batch import advected_guide_latents, encode_video_batch, physics_guide_latents


GAIN_TIMESTEPS = (750, 850, 950)
GAIN_SEEDS = (0, 1, 2, 3)


@dataclass
class GainWindows:
    """Encoded validation windows (see `prepare_gain_windows`)."""

    latents: torch.Tensor  # (N, C, F, h, w)
    first_frame_latents: torch.Tensor  # (N, C, h, w)
    prompt_embeds: torch.Tensor  # (N, L, D), one per window (repeated per frame at use)
    conditions: torch.Tensor  # (N, c, F, H, W) in [0, 1]
    other: torch.Tensor  # (N,) int64: the window whose condition is "another clip's"
    scenes: list[str]
    # With an advected guide: each window's first frame carried along the *other* window's ψ (N, C, F, h, w), so
    # that "another clip's ψ" swaps everything ψ feeds; None for a static guide (the first frame has no ψ in it).
    other_first_frame_latents: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.latents.shape[0]


def training_noise(unet: torch.nn.Module, shape: Sequence[int], generator: torch.Generator) -> torch.Tensor:
    """Noise of `shape` as the video U-Net was trained with it: frames correlated by its `noise_correlation`."""
    correlation = float(getattr(getattr(unet, "module", unet).config, "noise_correlation", 0.0) or 0.0)
    return mixed_video_noise(tuple(shape), correlation, generator)


def guide_settings(unet: torch.nn.Module) -> dict:
    """The first-frame guide a video U-Net was trained with, as `encode_video_batch` keywords."""
    config = getattr(unet, "module", unet).config
    return {
        "guide": getattr(config, "first_frame_guide", "static") or "static",
        "frames_per_unit": float(getattr(config, "guide_frames_per_unit", 1.0) or 1.0),
        "physics": dict(getattr(config, "physics_guide", None) or {}),
        "residual": bool(getattr(config, "residual_to_guide", False)),
    }


def other_clip_index(scenes: Sequence[str]) -> torch.Tensor:
    """For each window i, a window of another scene: start half-way round the list, step on until the scene differs.

    With a single scene (micro test data) the window half-way round is taken: another time of the same scene,
    which `motion_control_gain` reports as `gain_scenes: 1`.
    """
    n = len(scenes)
    if n < 2:
        raise ValueError(f"other_clip_index: expected >= 2 windows, got {n}")
    single_scene = len(set(scenes)) == 1
    other = []
    for i in range(n):
        j = (i + max(1, n // 2)) % n
        while scenes[j] == scenes[i] and not single_scene:
            j = (j + 1) % n
        other.append(j)
    return torch.tensor(other, dtype=torch.int64)


def window_indices(num_windows: int, max_windows: int) -> list[int]:
    """`max_windows` indices spread evenly over `num_windows` (all of them if there are fewer)."""
    if num_windows <= max_windows:
        return list(range(num_windows))
    if max_windows <= 1:
        return [num_windows // 2] if max_windows == 1 else []
    return sorted({round(i * (num_windows - 1) / (max_windows - 1)) for i in range(max_windows)})


@torch.no_grad()
def prepare_gain_windows(
    dataset: SmokeDataset,
    vae,
    tokenizer,
    text_encoder,
    condition: str,
    max_windows: int = 48,
    batch_size: int = 8,
    guide: str = "static",
    frames_per_unit: float = 1.0,
    physics: dict | None = None,
    residual: bool = False,
) -> GainWindows:
    """Encode up to `max_windows` evenly spread windows of a "video" `SmokeDataset` (latent means, prompts, condition).

    `guide` / `frames_per_unit`: the U-Net's first-frame guide (`encode_video_batch`); with "advected" the guide
    (or "physics", with the `physics` settings) is built twice: along each window's own ψ and along the other
    window's ψ, so that G's "another clip's ψ"
    swaps everything ψ feeds (the OMCM's image and the guide); `omcm_gain` then swaps the OMCM's image alone.
    `residual` (a `residual_to_guide` U-Net): the latents are each window's residual to its own guide, the
    sample the U-Net denoises; swapping conditions leaves that noisy input as it is, as for the latents.
    """
    if dataset.kind != "video":
        raise ValueError(f"prepare_gain_windows: expected a 'video' SmokeDataset, got kind {dataset.kind!r}")
    subset = Subset(dataset, window_indices(len(dataset), max_windows))
    parts: dict[str, list] = {"latents": [], "first": [], "embeds": [], "conditions": [], "scenes": []}
    frames0, psi0 = [], []  # for the guide carried along another window's ψ
    for batch in DataLoader(subset, batch_size=batch_size, shuffle=False, num_workers=0):
        if guide in ("advected", "physics"):
            frames0.append(batch["video"][:, 0])
            psi0.append(batch["psi"][:, 0, 0])
        inputs = encode_video_batch(
            batch,
            vae,
            tokenizer,
            text_encoder,
            condition=condition,
            guide=guide,
            frames_per_unit=frames_per_unit,
            physics=physics,
            residual=residual,
        )
        frames = inputs.latents.shape[2]
        parts["latents"].append(inputs.latents)
        parts["first"].append(inputs.first_frame_latents)
        parts["embeds"].append(inputs.prompt_embeds[::frames])  # one per window
        parts["conditions"].append(inputs.conditions)
        parts["scenes"].extend(batch["scene"])
    other = other_clip_index(parts["scenes"])
    other_first = None
    if guide in ("advected", "physics"):
        first, fields = torch.cat(frames0), torch.cat(psi0)[other]
        frames = parts["latents"][0].shape[2]
        settings = PhysicsGuideSettings.from_dict(dict(physics or {}))
        other_first = torch.cat(
            [
                advected_guide_latents(
                    vae, first[i : i + batch_size], fields[i : i + batch_size], frames, frames_per_unit
                )
                if guide == "advected"
                else physics_guide_latents(
                    vae, first[i : i + batch_size], fields[i : i + batch_size], frames, settings
                )
                for i in range(0, len(first), batch_size)
            ]
        )
    return GainWindows(
        latents=torch.cat(parts["latents"]),
        first_frame_latents=torch.cat(parts["first"]),
        prompt_embeds=torch.cat(parts["embeds"]),
        conditions=torch.cat(parts["conditions"]),
        other=other,
        scenes=parts["scenes"],
        other_first_frame_latents=other_first,
    )


def epsilon_from_prediction(
    scheduler: SchedulerMixin, prediction: torch.Tensor, noisy: torch.Tensor, timestep: int
) -> torch.Tensor:
    """The model output in ε units under `scheduler.config.prediction_type` (x_t = √ᾱ x0 + √(1−ᾱ) ε)."""
    alpha_bar = scheduler.alphas_cumprod[timestep].to(prediction.device, torch.float32)
    a, s = alpha_bar.sqrt(), (1.0 - alpha_bar).sqrt()
    kind = scheduler.config.prediction_type
    if kind == "epsilon":
        return prediction.float()
    if kind == "v_prediction":  # v = a ε − s x0  =>  ε = a v + s x_t
        return a * prediction.float() + s * noisy.float()
    if kind == "sample":
        return (noisy.float() - a * prediction.float()) / s
    raise ValueError(f"prediction_type: expected 'epsilon', 'v_prediction' or 'sample', got {kind!r}")


@torch.no_grad()
def motion_control_gain(
    unet: UNetMotionControlModel,
    adapter: MotionControlAdapter,
    scheduler: SchedulerMixin,
    windows: GainWindows,
    timesteps: Sequence[int] = GAIN_TIMESTEPS,
    seeds: Sequence[int] = GAIN_SEEDS,
    batch_size: int = 8,
    motion_scale: float = 1.0,
) -> dict:
    """G and its parts on encoded `windows` (see the module docstring). Deterministic for given seeds."""
    if not timesteps or not seeds:
        raise ValueError(f"motion_control_gain: expected timesteps and seeds, got {timesteps!r} and {seeds!r}")
    was_training = unet.training, adapter.training
    unet.eval()
    adapter.eval()
    device = windows.latents.device
    frames = windows.latents.shape[2]
    n = len(windows)
    # Summed errors per variant and (seed, t): own / other condition; "omcm": another clip's ψ image to the OMCM
    # only, the guide kept (with an advected guide); "off": no OMCM features, everything else the window's own.
    sums = {name: {(s, t): 0.0 for s in seeds for t in timesteps} for name in ("own", "other", "omcm", "off")}
    own_sum, other_sum = sums["own"], sums["other"]
    guided = windows.other_first_frame_latents is not None
    change_sq, own_sq = 0.0, 0.0
    try:
        for seed in seeds:
            generator = torch.Generator().manual_seed(int(seed))
            for t in timesteps:
                noise = training_noise(unet, windows.latents.shape, generator).to(device)  # fixed for own and other
                timestep = torch.tensor([int(t)], device=device)
                noisy = scheduler.add_noise(windows.latents, noise, timestep)  # (N, C, F, h, w)
                for start in range(0, n, batch_size):
                    rows = slice(start, min(n, start + batch_size))
                    kwargs = {
                        "encoder_hidden_states": windows.prompt_embeds[rows].repeat_interleave(frames, dim=0),
                        "first_frame_latents": windows.first_frame_latents[rows],
                        "motion_scale": motion_scale,
                    }
                    eps = {}
                    variants = [
                        ("own", windows.conditions[rows], windows.first_frame_latents[rows]),
                        (
                            "other",
                            windows.conditions[windows.other[rows]],
                            windows.other_first_frame_latents[rows] if guided else windows.first_frame_latents[rows],
                        ),
                    ]
                    if guided:
                        variants.append(
                            ("omcm", windows.conditions[windows.other[rows]], windows.first_frame_latents[rows])
                        )
                    variants.append(("off", None, windows.first_frame_latents[rows]))
                    target = noise[rows].float()
                    for name, cond, first in variants:
                        features = None if cond is None else adapter(cond.to(adapter.dtype))  # None: the OMCM off
                        prediction = unet(
                            noisy[rows],
                            timestep,
                            motion_control_features=features,
                            **{**kwargs, "first_frame_latents": first},
                        ).sample
                        eps[name] = epsilon_from_prediction(scheduler, prediction, noisy[rows], int(t))
                        sums[name][seed, t] += float((eps[name] - target).square().flatten(1).mean(1).sum())
                    change_sq += float((eps["own"] - eps["other"]).square().sum())
                    own_sq += float(eps["own"].square().sum())
    finally:
        unet.train(was_training[0])
        adapter.train(was_training[1])

    def ratio(keys) -> float:
        return sum(own_sum[k] for k in keys) / sum(other_sum[k] for k in keys)

    keys = list(own_sum)
    per_seed = {str(s): ratio([k for k in keys if k[0] == s]) for s in seeds}
    seed_values = list(per_seed.values())
    mean = sum(seed_values) / len(seed_values)
    spread = math.sqrt(sum((g - mean) ** 2 for g in seed_values) / max(1, len(seed_values) - 1))
    extra = {}
    if guided:  # what the OMCM alone adds beyond the advected guide
        extra["omcm_gain"] = sum(own_sum[k] for k in keys) / sum(sums["omcm"][k] for k in keys)
    return {
        **extra,
        "motion_control_gain": ratio(keys),
        "gain_per_timestep": {str(t): ratio([k for k in keys if k[1] == t]) for t in timesteps},
        "gain_per_seed": per_seed,
        "gain_seed_std": spread,
        "loss_own": sum(own_sum.values()) / (n * len(keys)),
        "loss_other": sum(other_sum.values()) / (n * len(keys)),
        "gain_vs_off": sum(own_sum.values()) / sum(sums["off"].values()),
        "loss_off": sum(sums["off"].values()) / (n * len(keys)),
        "output_change": math.sqrt(change_sq / own_sq) if own_sq > 0 else 0.0,
        "gain_windows": n,
        "gain_scenes": len(set(windows.scenes)),
        "gain_seeds": len(seeds),
        "gain_timesteps": list(map(int, timesteps)),
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description="Motion-control gain G of a saved MotionControlVideoPipeline folder.")
    parser.add_argument("--pipeline", required=True, help="MotionControlVideoPipeline save_pretrained folder")
    parser.add_argument("--data", required=True, help="dataset root written by `smoke-video build-dataset`")
    parser.add_argument("--split", default="val", choices=("train", "val", "test"))
    parser.add_argument("--num_frames", type=int, default=None, help="frames per window (default: the dataset's)")
    parser.add_argument("--sample_stride", type=int, default=None, help="stored frames between window frames")
    parser.add_argument("--window_step", type=int, default=1, help="stored frames between window starts")
    parser.add_argument("--max_windows", type=int, default=48)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(GAIN_SEEDS))
    parser.add_argument("--timesteps", type=int, nargs="+", default=list(GAIN_TIMESTEPS))
    parser.add_argument("--batch_size", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--output", default=None, help="also write the result as JSON here")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict:
    from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline

    args = parse_args(argv)
    set_torch_threads(args.threads)
    pipe = MotionControlVideoPipeline.from_pretrained(args.pipeline, local_files_only=True)
    dataset = SmokeDataset(
        args.data, "video", args.split, args.num_frames, args.sample_stride, window_step=args.window_step
    )
    condition = pipe.motion_control_adapter.config.condition
    windows = prepare_gain_windows(
        dataset,
        pipe.vae,
        pipe.tokenizer,
        pipe.text_encoder,
        condition,
        args.max_windows,
        args.batch_size,
        **guide_settings(pipe.unet),
    )
    result = motion_control_gain(
        pipe.unet, pipe.motion_control_adapter, pipe.scheduler, windows, args.timesteps, args.seeds, args.batch_size
    )
    result.update(pipeline=str(args.pipeline), split=args.split, condition=condition)
    text = json.dumps(result, indent=2)
    if args.output:
        from smoke_video.atomic import atomic_write_text

        atomic_write_text(args.output, text + "\n")
    print(text)
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
