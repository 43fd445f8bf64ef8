"""Does a `SmokeVideoPipeline` meet its quality targets? Runners that measure each stage on a dataset's test split.

Every figure comes with its floor (the same architecture with random weights, `random_weights_like`, or chance),
its "another clip" baseline and its ceiling (an autoencoder round trip, or the ground truth), see `quality_table`.
The stages are measured where their inputs are the ground truth, so that one stage's errors do not hide
another's:

- sketch -> ψ (`stream_quality`): the stream stage on `sketch_to_psi` samples, Pearson and whole-field velocity
  cosine (`psi_agreement`) against the true ψ; ceiling the ψ autoencoder's reconstruction of the true ψ;
- autoencoders (`autoencoder_quality`): ψ reconstruction Pearson, frame PSNR of both frame VAEs, sketch and
  masked-sketch reconstruction MSE (in the VAEs' [-1, 1] input units) against an all-background sketch;
- video stage (`motion_control_quality.video_stage_quality`): true first frame + true ψ image -> video;
- whole pipeline (`whole_pipeline_quality`): sketch + masked sketch + prompt -> ψ, first frame, video; the colour
  check (`colour_match`) and frame 0 against the generated first frame; `generate_seconds`, the cost.

Every stochastic call gets `torch.Generator().manual_seed(seed)` for each seed of the run, the same for the
model, its floor and its controls, so they differ only in what is compared.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from diffusers import ModelMixin

from smoke_video.eval.colour_match import chance_accuracy, classify_frame, prompt_colours
from smoke_video.eval.physics import PhysicsConfig, video_physics
from smoke_video.eval.psi_agreement import pearson, velocity_cosine
from smoke_video.eval.psnr_ssim import psnr_per_frame
from smoke_video.eval.quality_table import QualityRow, at_least
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.smoke_video_call import sketch_steps


@dataclass(frozen=True)
class QualityConfig:
    """What one pipeline-quality run measures (defaults: the protocol BENCHMARKS.md reports)."""

    split: str = "test"  # dataset split the samples come from
    n_sketches: int = 20  # samples per measurement (fewer when the split has fewer)
    seeds: tuple[int, ...] = (0, 1)  # generator seeds: every sample runs once per seed
    num_frames: int = 16  # frames per generated video
    # denoising steps of every stage, as `smoke-video generate --steps`; None: the model's own (the video U-Net's
    # recorded count; 25 for sketch->ψ)
    num_inference_steps: int | None = None
    guidance_scale: float | None = None  # classifier-free guidance of the video stage; None: the model's own
    noise_correlation: float | None = None  # frame correlation of the video's initial noise; None: the model's own
    first_frame_guidance_scale: float | None = None  # the first-frame stage's guidance; None: the model's own
    psi_guidance_scale: float | None = None  # the sketch->ψ stage's sketch guidance; None: the model's own
    sample_stride: int | None = None  # stored frames between video frames; None: the dataset's
    floor_seed: int = 1234  # weight seed of the random-weight floor
    cost_runs: int = 3  # timed `generate` calls (after one warm-up); the median is reported
    flow_method: str = "dis"  # optical flow of the motion metrics (eval.motion)


def random_weights_like(pipe: SmokeVideoPipeline, seed: int) -> SmokeVideoPipeline:
    """The same architecture and configs (ψ scale, latent scaling, schedulers, tokenizer) with fresh random weights.

    Each model is rebuilt from its own config after `torch.manual_seed(seed)`, inside `fork_rng` so the caller's
    RNG is untouched: the untrained floor of a trained pipeline. For a preset-built pipeline this is the
    architecture `SmokeVideoPipeline.from_preset(preset, seed)` builds; for a trained folder it also keeps what
    training wrote into the configs (measured `scaling_factor`, `psi_scale`), and it needs no preset name.
    """
    components = {}
    with torch.random.fork_rng(devices=[]):
        for name, component in pipe.components.items():
            if isinstance(component, ModelMixin):
                torch.manual_seed(seed)
                component = type(component).from_config(component.config).eval()
            elif isinstance(component, nn.Module):  # transformers models (the text encoder)
                torch.manual_seed(seed)
                component = type(component)(component.config).eval()
            components[name] = component
    floor = type(pipe)(**components, **pipe.sampling_defaults())
    floor.set_progress_bar_config(disable=True)
    return floor


def generator(seed: int) -> torch.Generator:
    """The one generator kind every run uses (CPU, so results do not depend on the device)."""
    return torch.Generator().manual_seed(seed)


@torch.no_grad()
def reconstruct(vae: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Autoencoder round trip of (B, C, H, W) in the VAE's input units: decode(posterior mode of encode(x))."""
    return vae.decode(vae.encode(x.to(vae.dtype)).latent_dist.mode()).sample.float()


def frame_psnr(pred: torch.Tensor, ref: torch.Tensor) -> np.ndarray:
    """PSNR (dB) of each image of two (B, 3, H, W) batches in [0, 1]."""
    return psnr_per_frame(pred, ref).numpy().astype(np.float64)


def mean(values: Any) -> float:
    """Mean of a list of numbers or booleans; NaN for an empty list."""
    values = np.asarray(values, dtype=np.float64)
    return float(values.mean()) if values.size else float("nan")


def bounded_row(
    metric: str, values: dict, target: str, bound: float, n: int, note: str = "", ceiling: float | None = None
) -> QualityRow:
    """A row of the means of `values`' "model", "floor", "baseline" (and "ceiling", else `ceiling`) lists, met
    when the model's mean is at least `bound` (`target` says so in the table)."""
    model = mean(values["model"])
    top = mean(values["ceiling"]) if "ceiling" in values else ceiling
    floor, baseline = mean(values["floor"]), mean(values["baseline"])
    return QualityRow(metric, model, floor, baseline, top, target, at_least(model, bound), n, note)


def flow_cosine(video: np.ndarray, psi: np.ndarray, config: QualityConfig) -> float:
    """Optical-flow cosine of a video (F, H, W, 3) in [0, 1] vs the flow ψ (P, h, w) implies (`eval.motion`).

    As `smoke-video eval` measures it (`video_physics`: inside the smoke mask, where ψ moves); a video with no
    visible smoke has no motion to agree and scores 0 (the metric itself gives NaN there).
    """
    value = video_physics(video, psi, PhysicsConfig(flow_method=config.flow_method))["motion_cosine"]
    return 0.0 if np.isnan(value) else float(value)


# ---- sketch -> ψ ---------------------------------------------------------------------------------------------


@torch.no_grad()
def generate_psi(
    pipe: SmokeVideoPipeline, sketches: torch.Tensor, seed: int, steps: int, guidance_scale: float | None = None
) -> np.ndarray:
    """ψ (B, H, W) the stream stage generates from (B, 1, H, W) sketches, one `seed` generator per sketch;
    `guidance_scale` the sketch guidance (None: the pipeline's `psi_guidance_scale`)."""
    height, width = sketches.shape[-2:]
    out = pipe.stream_pipeline(
        sketches,
        height=height,
        width=width,
        num_inference_steps=steps,
        guidance_scale=guidance_scale,
        generator=[generator(seed) for _ in range(len(sketches))],
        output_type="pt",
    )
    return out.psi[:, 0].numpy()


def stream_quality(
    pipe: SmokeVideoPipeline,
    floor: SmokeVideoPipeline,
    samples: list[dict],
    partners: list[int],
    config: QualityConfig,
) -> tuple[list[QualityRow], dict]:
    """Sketch -> ψ: Pearson and velocity cosine of generated ψ vs the true ψ, with floor, baseline and ceiling."""
    sketches = torch.stack([s["sketch"] for s in samples])  # (N, 1, H, W)
    psi = torch.stack([s["psi"] for s in samples])  # (N, 1, H, W), physical
    true = psi[:, 0].numpy()
    vae = pipe.psi_vae
    recon = vae.denormalize_psi(reconstruct(vae, vae.normalize_psi(psi)))[:, 0].numpy()
    other = true[partners]
    raw: dict[str, Any] = {"pearson": {}, "velocity_cosine": {}}
    for name, source in (("model", pipe), ("floor", floor)):
        generated = np.concatenate(
            [
                generate_psi(
                    source, sketches, s, sketch_steps(config.num_inference_steps, None), config.psi_guidance_scale
                )
                for s in config.seeds
            ]
        )
        reference = np.concatenate([true] * len(config.seeds))
        raw["pearson"][name] = pearson(generated, reference).tolist()
        raw["velocity_cosine"][name] = velocity_cosine(generated, reference).tolist()
    for key, metric in (("pearson", pearson), ("velocity_cosine", velocity_cosine)):
        raw[key]["baseline"] = metric(other, true).tolist()
        raw[key]["ceiling"] = metric(recon, true).tolist()
    n = len(samples) * len(config.seeds)
    note = (
        "floor: same architecture, random weights; baseline: the true ψ of another test sketch; "
        "ceiling: the pipeline's ψ autoencoder reconstruction of the true ψ"
    )
    rows = [
        bounded_row("sketch→ψ Pearson(ψ̂, ψ)", raw["pearson"], "≥ 0.65", 0.65, n, note),
        bounded_row("sketch→ψ whole-field velocity cosine", raw["velocity_cosine"], "≥ 0.50", 0.50, n),
    ]
    return rows, raw


# ---- autoencoders ----------------------------------------------------------------------------------------------


def autoencoder_quality(
    pipe: SmokeVideoPipeline,
    floor: SmokeVideoPipeline,
    psi_samples: list[dict],
    psi_partners: list[int],
    frames: torch.Tensor,
    frame_partners: list[int],
    masked_sketches: torch.Tensor,
) -> tuple[list[QualityRow], dict]:
    """Round trips through every VAE of the pipeline: ψ Pearson, frame PSNR, sketch and masked-sketch MSE.

    frames: (N, 3, H, W) test frames in [-1, 1]; masked_sketches: (M, 1, H, W) in [0, 1].
    """
    raw: dict[str, Any] = {}
    rows = []
    psi = torch.stack([s["psi"] for s in psi_samples])  # (N, 1, H, W)
    true = psi[:, 0].numpy()

    def psi_round_trip(source: SmokeVideoPipeline) -> np.ndarray:
        vae = source.psi_vae
        return vae.denormalize_psi(reconstruct(vae, vae.normalize_psi(psi)))[:, 0].numpy()

    raw["psi_pearson"] = {
        "model": pearson(psi_round_trip(pipe), true).tolist(),
        "floor": pearson(psi_round_trip(floor), true).tolist(),
        "baseline": pearson(true[psi_partners], true).tolist(),
    }
    note = "floor: random-weight ψ VAE; baseline: another test sketch's true ψ; ceiling: identity"
    rows.append(
        bounded_row("ψ autoencoder reconstruction Pearson", raw["psi_pearson"], "≥ 0.95", 0.95, len(true), note, 1.0)
    )
    reference = unit_rgb(frames)
    for name, label in (("frame_vae", "first-frame LDM VAE"), ("vae", "video VAE")):
        key = f"{name}_psnr"
        raw[key] = {
            source_name: frame_psnr(unit_rgb(reconstruct(getattr(source, name), frames)), reference).tolist()
            for source_name, source in (("model", pipe), ("floor", floor))
        }
        raw[key]["baseline"] = frame_psnr(reference[frame_partners], reference).tolist()
        note = "baseline: another test clip's frame; ceiling: identity (∞); test frames = video windows' first frames"
        rows.append(
            bounded_row(
                f"{label} frame PSNR (dB)", raw[key], "≥ 24", 24.0, len(frames), note if name == "frame_vae" else ""
            )
        )
    sketches = torch.stack([s["sketch"] for s in psi_samples])  # (N, 1, H, W) in [0, 1]
    for name, label, images in (
        ("psi_cond_vae", "sketch", sketches),
        ("frame_cond_vae", "masked sketch", masked_sketches),
    ):
        key = f"{name}_mse"
        pixels = images * 2.0 - 1.0  # the VAEs' input units, background -1
        raw[key] = {
            source_name: (reconstruct(getattr(source, name), pixels).clamp(-1, 1) - pixels)
            .pow(2)
            .mean(dim=(1, 2, 3))
            .tolist()
            for source_name, source in (("model", pipe), ("floor", floor))
        }
        raw[key]["baseline"] = (pixels + 1.0).pow(2).mean(dim=(1, 2, 3)).tolist()  # all background
        model, baseline = mean(raw[key]["model"]), mean(raw[key]["baseline"])
        rows.append(
            QualityRow(
                f"{label} autoencoder MSE ([-1, 1] units)",
                model,
                mean(raw[key]["floor"]),
                baseline,
                0.0,
                "< baseline",
                None if np.isnan(model) else bool(model < baseline),
                len(images),
                "baseline: an all-background (empty) sketch; ceiling: identity" if name == "psi_cond_vae" else "",
            )
        )
    return rows, raw


# ---- the whole pipeline ------------------------------------------------------------------------------------------


@torch.no_grad()
def run_pipeline(pipe: SmokeVideoPipeline, sample: dict, seed: int, config: QualityConfig) -> dict[str, np.ndarray]:
    """One `masked_sketch_to_frame` sample through the whole pipeline: psi (H, W), first_frame (H, W, 3), frames."""
    height, width = sample["sketch"].shape[-2:]
    out = pipe(
        sample["sketch"][None],
        sample["prompt"],
        first_frame_sketch=sample["masked_sketch"][None],
        num_frames=config.num_frames,
        height=height,
        width=width,
        num_inference_steps=config.num_inference_steps,
        guidance_scale=config.guidance_scale,
        first_frame_guidance_scale=config.first_frame_guidance_scale,
        psi_guidance_scale=config.psi_guidance_scale,
        noise_correlation=config.noise_correlation,
        generator=generator(seed),
        output_type="np",
    )
    return {"psi": out.psi[0], "first_frame": out.first_frame[0], "frames": out.frames[0]}


def whole_pipeline_quality(
    pipe: SmokeVideoPipeline,
    floor: SmokeVideoPipeline,
    samples: list[dict],
    partners: list[int],
    config: QualityConfig,
) -> tuple[list[QualityRow], dict]:
    """Sketch + masked sketch + prompt -> video: do the first frame and the video show the prompt's colours?

    Also: the first frame against the true frame of that sketch (PSNR), frame 0 of the video against the first
    frame it was conditioned on, and the video's optical flow against the ψ the pipeline generated.
    """
    prompts = [s["prompt"] for s in samples]
    named = [prompt_colours(p) for p in prompts]
    truth = unit_rgb(torch.stack([s["first_frame"] for s in samples]))  # (N, 3, H, W)
    truth_np = truth.permute(0, 2, 3, 1).numpy()
    raw: dict[str, Any] = {"model": {}, "floor": {}}
    for name, source in (("model", pipe), ("floor", floor)):
        runs = [run_pipeline(source, s, seed, config) for seed in config.seeds for s in samples]
        firsts = torch.from_numpy(np.stack([r["first_frame"] for r in runs])).permute(0, 3, 1, 2)  # (N*S, 3, H, W)
        video0 = torch.from_numpy(np.stack([r["frames"][0] for r in runs])).permute(0, 3, 1, 2)
        raw[name] = {
            "first_frame_psnr": frame_psnr(firsts, truth.repeat(len(config.seeds), 1, 1, 1)).tolist(),
            "frame0_psnr": frame_psnr(video0, firsts).tolist(),
            "vae_round_trip_psnr": frame_psnr(unit_rgb(reconstruct(source.vae, firsts * 2 - 1)), firsts).tolist(),
            "flow_cosine_vs_generated_psi": [flow_cosine(r["frames"], r["psi"][None], config) for r in runs],
        }
        for where, images in (
            ("first_frame", [r["first_frame"] for r in runs]),
            ("last_frame", [r["frames"][-1] for r in runs]),
        ):
            seen = [classify_frame(im) for im in images]
            wanted = named * len(config.seeds)
            raw[name][f"{where}_background_ok"] = [s.background == w.background for s, w in zip(seen, wanted)]
            raw[name][f"{where}_smoke_colour_ok"] = [s.smoke_colour == w.smoke_colour for s, w in zip(seen, wanted)]
    seen_truth = [classify_frame(im) for im in truth_np]
    raw["ground_truth"] = {
        "background_ok": [s.background == w.background for s, w in zip(seen_truth, named)],
        "smoke_colour_ok": [s.smoke_colour == w.smoke_colour for s, w in zip(seen_truth, named)],
    }
    raw["another_clip"] = {  # another clip's true frame, read against this prompt
        "background_ok": [seen_truth[j].background == w.background for j, w in zip(partners, named)],
        "smoke_colour_ok": [seen_truth[j].smoke_colour == w.smoke_colour for j, w in zip(partners, named)],
        "first_frame_psnr": frame_psnr(truth[partners], truth).tolist(),
    }
    raw["frame_vae_first_frame_psnr"] = frame_psnr(
        unit_rgb(reconstruct(pipe.frame_vae, truth * 2 - 1)), truth
    ).tolist()
    chance = chance_accuracy()
    n = len(samples) * len(config.seeds)
    untrained = ", ".join(
        f"{where.replace('_', ' ')} {key.replace('_', ' ')} {mean(raw['floor'][f'{where}_{key}_ok']):.3f}"
        for where in ("first_frame", "last_frame")
        for key in ("background", "smoke_colour")
    )
    colour_note = (
        "classifier eval/colour_match.py; floor: chance (a uniform guess over the vocabulary); baseline: another "
        "test clip's true frame read against this prompt; ceiling: the true frame's own classification; target: "
        f"our reading, the issue names no number. The random-weight pipeline scores: {untrained}"
    )
    rows = []
    for where, label in (("first_frame", "generated first frame"), ("last_frame", "video's last frame")):
        for key, word in (("background", "background"), ("smoke_colour", "smoke colour")):
            model = mean(raw["model"][f"{where}_{key}_ok"])
            ceiling = mean(raw["ground_truth"][f"{key}_ok"])
            rows.append(
                QualityRow(
                    f"{label}: {word} = the prompt's (accuracy)",
                    model,
                    chance[key],
                    mean(raw["another_clip"][f"{key}_ok"]),
                    ceiling,
                    "≥ ceiling − 0.10",
                    at_least(model, ceiling - 0.10),
                    n,
                    colour_note,
                )
            )
    model = mean(raw["model"]["first_frame_psnr"])
    rows.append(
        QualityRow(
            "first frame vs the sketch's true frame, PSNR (dB)",
            model,
            mean(raw["floor"]["first_frame_psnr"]),
            mean(raw["another_clip"]["first_frame_psnr"]),
            mean(raw["frame_vae_first_frame_psnr"]),
            n=n,
            note="baseline: another test clip's true frame; ceiling: the frame VAE's reconstruction of the true frame",
        )
    )
    for stat, fn in (("min", min), ("mean", mean)):
        rows.append(
            QualityRow(
                f"whole pipeline: video frame 0 vs its generated first frame, PSNR {stat} (dB)",
                fn(raw["model"]["frame0_psnr"]),
                fn(raw["floor"]["frame0_psnr"]),
                ceiling=fn(raw["model"]["vae_round_trip_psnr"]),
                n=n,
                note="ceiling: the video VAE's round trip of the generated first frame" if stat == "min" else "",
            )
        )
    rows.append(
        QualityRow(
            "whole pipeline: optical-flow cosine vs the generated ψ̂",
            mean(raw["model"]["flow_cosine_vs_generated_psi"]),
            mean(raw["floor"]["flow_cosine_vs_generated_psi"]),
            n=n,
        )
    )
    return rows, raw


@torch.no_grad()
def generate_seconds(pipe: SmokeVideoPipeline, sample: dict, config: QualityConfig) -> tuple[list[QualityRow], dict]:
    """Wall time of one whole-pipeline call (`config.num_frames` frames): median of `cost_runs` after a warm-up."""
    run_pipeline(pipe, sample, 0, config)
    times = []
    for run in range(config.cost_runs):
        start = time.perf_counter()
        run_pipeline(pipe, sample, run, config)
        times.append(time.perf_counter() - start)
    seconds, threads = statistics.median(times), torch.get_num_threads()
    met = None  # decided only for the target's setting: >= 16 frames, >= 25 steps, and 2 threads unless faster
    steps = "the model's own" if config.num_inference_steps is None else str(config.num_inference_steps)
    if config.num_frames >= 16 and (config.num_inference_steps is None or config.num_inference_steps >= 25):
        met = True if seconds <= 5.0 else (False if threads >= 2 else None)
    row = QualityRow(
        f"generate: {config.num_frames} frames, {steps} steps, {threads} thread(s) (s)",
        seconds,
        target="≤ 5 s on 2 cores",
        met=met,
        n=config.cost_runs,
        note="the pipeline call only (no loading, no mp4 writing), median after one warm-up; met? is decided only at "
        "≥ 16 frames and ≥ 25 steps, and left open (—) when slower than 5 s on 1 thread",
    )
    return [row], {"seconds": times, "threads": threads}
