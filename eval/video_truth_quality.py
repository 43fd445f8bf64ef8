"""The video stage against the truth it should reproduce, beside what it is given (the non-learned baselines).

Each test window (one per test scene, its first `num_frames` frames every `sample_stride` stored frames) conditions
the video stage exactly as `SmokeVideoPipeline` does: its prompt, its true first frame, the ψ image and ψ of that
first frame. Every row is one way of making frames 1..F-1 from those inputs, scored against the window's true
frames by `video_fidelity` (PSNR, SSIM, flow direction vs the truth's own flow, speed ratio, last-frame smoke
colour error, frame 0 vs the first frame):

- learned: `shipped` (the stage's recorded defaults), `OMCM alone` (guide_scale 0: the guide is the first frame
  repeated, only the OMCM sees ψ), `motion off` (motion_scale 0: neither sees ψ), and `strength S` for each of
  `VideoTruthConfig.strengths` (the shipped defaults but SDEdit's strength: how much the learned refinement adds
  to, or takes from, the guide), `strength S, N steps` for each (S, N) of `VideoTruthConfig.samplings` (the same
  with N denoising steps; strength 1 with one step from t = T is an x0-predicting model's mean);
- not learned: `frozen` (the first frame repeated), `advected guide` (the first frame carried along ψ's steady
  flow, `psi_advection`), `physics guide` (the first frame's smoke simulated under ψ guidance and buoyancy,
  `sim.video_guide`, with the stage's recorded settings); `autoencoder round trip` (the true frames through the
  stage's VAE: the ceiling of anything decoded from its latents).

The learned rows run once per seed; the others do not depend on one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from smoke_video.eval.motion_control_quality import psi_image_tensor
from smoke_video.eval.pipeline_quality import reconstruct
from smoke_video.eval.quality_table import QualityRow, at_least
from smoke_video.eval.video_fidelity import FIDELITY_KEYS, video_fidelity
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.psi_advection import advect_image, flow_from_psi
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.video_guide import physics_guide_frames


LEARNED = ("shipped", "OMCM alone", "motion off")
BASELINES = ("frozen", "advected guide", "physics guide", "autoencoder round trip")


@dataclass(frozen=True)
class VideoTruthConfig:
    """What one run measures."""

    split: str = "test"
    n_scenes: int = 20  # windows: the first of each of this many scenes of the split
    seeds: tuple[int, ...] = (0, 1)
    num_frames: int = 16
    num_inference_steps: int | None = None  # the video stage's; None: its recorded default (its U-Net's)
    guidance_scale: float | None = None  # the video stage's classifier-free guidance; None: its recorded default
    strengths: tuple[float, ...] = ()  # extra learned rows: the shipped defaults at these SDEdit strengths
    # extra learned rows: (strength, denoising steps[, residual_scale]); the scale None: the recorded default
    samplings: tuple[tuple[float, int] | tuple[float, int, float | None], ...] = ()


def first_windows(data: str, config: VideoTruthConfig) -> list[dict[str, Any]]:
    """The first window of each of the split's first `n_scenes` scenes (the reader's "video" samples)."""
    dataset = SmokeDataset(data, "video", config.split, sample_frames=config.num_frames)
    indices = [index for index in range(len(dataset)) if dataset.locate(index)[1] == 0][: config.n_scenes]
    if not indices:
        raise ValueError(f"first_windows: expected scenes in the {config.split!r} split of {data!r}, got none")
    return [dataset[i] for i in indices]


def _unit(frames: torch.Tensor) -> np.ndarray:
    """(F, 3, H, W) in [-1, 1] -> (F, H, W, 3) in [0, 1]."""
    return unit_rgb(frames).permute(0, 2, 3, 1).numpy()


def baseline_video(name: str, pipe: MotionControlVideoPipeline, window: dict, num_frames: int) -> np.ndarray:
    """One non-learned row's frames (F, H, W, 3) in [0, 1] for a window."""
    truth = _unit(window["video"])
    psi = window["psi"][0, 0]
    if name == "frozen":
        return np.repeat(truth[:1], num_frames, axis=0)
    if name == "advected guide":
        fpu = float(getattr(pipe.unet.config, "guide_frames_per_unit", 1.0))
        frames = advect_image(window["first_frame"][None], flow_from_psi(psi[None]), num_frames, fpu)
        return _unit(frames[0].permute(1, 0, 2, 3))
    if name == "physics guide":
        return physics_guide_frames(truth[0], psi.numpy(), num_frames, pipe.physics_guide_settings())
    if name == "autoencoder round trip":
        return _unit(reconstruct(pipe.vae, window["video"]))
    raise ValueError(f"baseline_video: expected one of {BASELINES}, got {name!r}")


@torch.no_grad()
def learned_video(
    name: str, pipe: MotionControlVideoPipeline, window: dict, seed: int, config: VideoTruthConfig
) -> np.ndarray:
    """One learned row's frames (F, H, W, 3) in [0, 1]: the stage at its recorded defaults, or an ablation."""
    scales = {"shipped": (1.0, None), "OMCM alone": (1.0, 0.0), "motion off": (0.0, None)}
    strength, steps, residual_scale = None, config.num_inference_steps, None
    if name.startswith("strength "):
        value, *rest = name.removeprefix("strength ").split(", ")
        strength, name = float(value), "shipped"
        for part in rest:
            if part.startswith("residual "):
                residual_scale = float(part.removeprefix("residual "))
            else:
                steps = int(part.removesuffix(" steps").removesuffix(" step"))
    if name not in scales:
        raise ValueError(
            f"learned_video: expected one of {LEARNED} or 'strength S[, N steps][, residual R]', got {name!r}"
        )
    motion_scale, guide_scale = scales[name]
    psi = window["psi"][0, 0]
    first = unit_rgb(window["first_frame"])
    image = psi_image_tensor(psi.numpy())
    height, width = first.shape[-2:]
    return pipe(
        window["prompt"],
        first_frame=first[None],
        psi_images=image[None],
        psi=psi[None],
        num_frames=config.num_frames,
        height=height,
        width=width,
        num_inference_steps=steps,
        guidance_scale=config.guidance_scale,
        motion_scale=motion_scale,
        guide_scale=guide_scale,
        strength=strength,
        residual_scale=residual_scale,
        generator=torch.Generator().manual_seed(seed),
        output_type="np",
    ).frames[0]


def sampling_row(strength: float, steps: int, residual_scale: float | None = None) -> str:
    """The row name of one `VideoTruthConfig.samplings` entry, e.g. "strength 1, 1 step, residual 0.5"."""
    name = f"strength {strength:g}, {steps} step{'s' if steps != 1 else ''}"
    return name if residual_scale is None else f"{name}, residual {residual_scale:g}"


def video_truth_quality(
    pipe: MotionControlVideoPipeline, windows: list[dict], config: VideoTruthConfig, log: Any = None
) -> dict[str, dict[str, list[float]]]:
    """{row: {measure: [value per window (x seed for learned rows)]}} for every row of the module docstring."""
    log = log or (lambda message: None)
    pipe.set_progress_bar_config(disable=True)
    results: dict[str, dict[str, list[float]]] = {}
    for name in BASELINES:
        scores = [video_fidelity(baseline_video(name, pipe, w, config.num_frames), _unit(w["video"])) for w in windows]
        results[name] = {k: [s[k] for s in scores] for k in FIDELITY_KEYS}
        log(f"{name}: done")
    extra = [f"strength {s:g}" for s in config.strengths]
    extra += [sampling_row(*sampling) for sampling in config.samplings]
    for name in (*LEARNED, *extra):
        for seed in config.seeds:
            scores = [video_fidelity(learned_video(name, pipe, w, seed, config), _unit(w["video"])) for w in windows]
            results[f"{name} (seed {seed})"] = {k: [s[k] for s in scores] for k in FIDELITY_KEYS}
            log(f"{name} seed {seed}: done")
    return results


def summarise(results: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, float]]:
    """Means over windows, NaN-aware (a window without moving smoke has no flow direction)."""
    return {
        row: {k: float(np.nanmean(v)) if len(v) else float("nan") for k, v in m.items()} for row, m in results.items()
    }


def targets(summary: dict[str, dict[str, float]]) -> dict[str, str]:
    """The issue's targets as text, with the PSNR bar computed from this run's baselines."""
    bar = max(summary[name]["psnr"] for name in ("frozen", "advected guide", "physics guide")) + 0.5
    return {
        "psnr": f"≥ {bar:.2f} (best of frozen and the guides + 0.5)",
        "flow_direction": "≥ 0.85",
        "speed_ratio": "0.8–1.25",
        "colour_error": "≤ 0.08",
        "omcm": "OMCM alone − motion off ≥ 0.15 (flow direction)",
    }


def markdown_table(summary: dict[str, dict[str, float]]) -> str:
    """The rows x measures table, then the targets."""
    header = "| row | " + " | ".join(FIDELITY_KEYS) + " |\n|---|" + "---|" * len(FIDELITY_KEYS) + "\n"
    lines = [
        f"| {row} | " + " | ".join(f"{values[k]:.3f}" for k in FIDELITY_KEYS) + " |" for row, values in summary.items()
    ]
    bar = targets(summary)
    notes = "\n".join(f"- target {k}: {v}" for k, v in bar.items())
    return header + "\n".join(lines) + "\n\n" + notes + "\n"


def quality_rows(summary: dict[str, dict[str, float]], seeds: tuple[int, ...], n: int) -> list[QualityRow]:
    """`bench_trained_model.py`'s rows for this section, one set per seed: the shipped video against the issue's
    targets, with the first frame frozen as its floor, the better guide as its baseline and the autoencoder's round
    trip of the truth as its ceiling."""
    frozen, round_trip = summary["frozen"], summary["autoencoder round trip"]
    guide = max(("advected guide", "physics guide"), key=lambda name: summary[name]["psnr"])
    bar = max(frozen["psnr"], summary["advected guide"]["psnr"], summary["physics guide"]["psnr"]) + 0.5
    note = f"floor: the first frame frozen; baseline: the {guide} (the better guide by PSNR); ceiling: the truth "
    note += "through the stage's autoencoder; the other rows: benchmarks/bench_video_stage.py"
    rows = []
    for seed in seeds:
        ours = summary[f"shipped (seed {seed})"]
        gap = (
            summary[f"OMCM alone (seed {seed})"]["flow_direction"]
            - summary[f"motion off (seed {seed})"]["flow_direction"]
        )
        speed = ours["speed_ratio"]
        rows += [
            QualityRow(
                f"video vs truth, seed {seed}: PSNR of frames 1..F-1 (dB)",
                ours["psnr"], frozen["psnr"], summary[guide]["psnr"], round_trip["psnr"],
                f"≥ {bar:.2f}", at_least(ours["psnr"], bar), n, note,
            ),
            QualityRow(
                f"video vs truth, seed {seed}: flow direction vs the truth's flow",
                ours["flow_direction"], frozen["flow_direction"], summary[guide]["flow_direction"],
                round_trip["flow_direction"], "≥ 0.85", at_least(ours["flow_direction"], 0.85), n,
            ),
            QualityRow(
                f"video vs truth, seed {seed}: speed / the truth's",
                speed, frozen["speed_ratio"], summary[guide]["speed_ratio"], round_trip["speed_ratio"],
                "0.8–1.25", None if math.isnan(speed) else 0.8 <= speed <= 1.25, n,
            ),
            QualityRow(
                f"video vs truth, seed {seed}: last-frame smoke colour error",
                ours["colour_error"], frozen["colour_error"], summary[guide]["colour_error"],
                round_trip["colour_error"], "≤ 0.08",
                None if math.isnan(ours["colour_error"]) else ours["colour_error"] <= 0.08, n,
            ),
            QualityRow(
                f"video vs truth, seed {seed}: OMCM alone − motion off, flow direction",
                gap, target="≥ 0.15", met=at_least(gap, 0.15), n=n,
                note="OMCM alone: guide_scale 0 (the guide is the first frame repeated); motion off: motion_scale 0",
            ),
        ]  # fmt: skip
    return rows
