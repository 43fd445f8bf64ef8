"""One pipeline-quality run: pick the test samples, run every stage's measurement, collect rows and raw values."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from smoke_video.eval.motion_control_quality import video_stage_quality
from smoke_video.eval.pipeline_quality import (
    QualityConfig,
    autoencoder_quality,
    generate_seconds,
    random_weights_like,
    stream_quality,
    whole_pipeline_quality,
)
from smoke_video.eval.quality_samples import load_samples, pairing_summary, partner_indices
from smoke_video.eval.quality_table import QualityRow
from smoke_video.eval.video_truth_quality import (
    VideoTruthConfig,
    first_windows,
    quality_rows,
    summarise,
    video_truth_quality,
)
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline


# G needs the training objective's fixed-noise loss; it belongs to train/ and is not re-implemented here.
G_NOT_MEASURED = QualityRow(
    "motion control: G = loss(own ψ) / loss(other clip's ψ), t ∈ {750, 850, 950}",
    None,
    target="≤ 0.90",
    note="not measured by this run (a training signal on the val split): the OMCM stage logs it; re-evaluate a "
    "video-stage folder with `python -m smoke_video.train.motion_control_gain --pipeline F --data D`",
)


SECTIONS = ("sketch->psi", "autoencoders", "whole pipeline", "video stage", "video vs truth", "cost")  # run order


def video_vs_truth(pipe: SmokeVideoPipeline, data: str | Path, config: QualityConfig) -> tuple[list[QualityRow], dict]:
    """The video stage on the first window of each of `n_sketches` test scenes against the truth (`video_truth_quality`)."""
    truth_config = VideoTruthConfig(
        split=config.split,
        n_scenes=config.n_sketches,
        seeds=config.seeds,
        num_frames=config.num_frames,
        num_inference_steps=config.num_inference_steps,
        guidance_scale=config.guidance_scale,  # None: the video stage's own, the pipeline's video_guidance_scale
    )
    windows = first_windows(str(data), truth_config)
    results = video_truth_quality(pipe.video_pipeline, windows, truth_config)
    summary = summarise(results)
    return quality_rows(summary, config.seeds, len(windows)), {"summary": summary, "per_window": results}


def evaluate_pipeline(
    pipe: SmokeVideoPipeline,
    data: str | Path,
    config: QualityConfig = QualityConfig(),
    floor: SmokeVideoPipeline | None = None,
    log: Any = None,
    sections: tuple[str, ...] = SECTIONS,
) -> dict[str, Any]:
    """Every measurement of `pipeline_quality` on `config.split` of the dataset at `data` (or those of `sections`,
    a subset of `SECTIONS`: e.g. the sketch->ψ stage alone on more sketches and seeds).

    `floor` defaults to `random_weights_like(pipe, config.floor_seed)`. `log(message)` reports progress.
    Returns {"rows": [QualityRow], "raw": per-sample values, "pairing": samples / scenes / same-scene partners per
    sample kind, "seconds": wall time per section, "config": the QualityConfig}.
    """
    if not config.seeds:
        raise ValueError("evaluate_pipeline: expected at least one seed, got none")
    unknown = [name for name in sections if name not in SECTIONS]
    if unknown or not sections:
        raise ValueError(f"sections: expected a non-empty subset of {list(SECTIONS)}, got {list(sections)}")
    log = log or (lambda message: None)
    pipe.set_progress_bar_config(disable=True)
    floor = floor if floor is not None else random_weights_like(pipe, config.floor_seed)
    floor.set_progress_bar_config(disable=True)
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[name] = now - clock
        clock = now
        log(f"{name}: {seconds[name]:.1f} s")

    n = config.n_sketches
    psi_samples = load_samples(data, "sketch_to_psi", config.split, n)
    windows = load_samples(
        data,
        "video",
        config.split,
        n,
        sample_frames=config.num_frames,
        sample_stride=config.sample_stride,
        window_step=1,
    )
    pairs = load_samples(data, "masked_sketch_to_frame", config.split, n)
    samples = {"sketch_to_psi": psi_samples, "video": windows, "masked_sketch_to_frame": pairs}
    scenes = {kind: [s["scene"] for s in items] for kind, items in samples.items()}
    partners = {kind: partner_indices(names) for kind, names in scenes.items()}
    pairing = {kind: pairing_summary(scenes[kind], partners[kind]) for kind in samples}
    lap("load samples")

    measurements = {
        "sketch->psi": lambda: stream_quality(pipe, floor, psi_samples, partners["sketch_to_psi"], config),
        "autoencoders": lambda: autoencoder_quality(
            pipe,
            floor,
            psi_samples,
            partners["sketch_to_psi"],
            torch.stack([w["first_frame"] for w in windows]),
            partners["video"],
            torch.stack([p["masked_sketch"] for p in pairs]),
        ),
        "whole pipeline": lambda: whole_pipeline_quality(
            pipe, floor, pairs, partners["masked_sketch_to_frame"], config
        ),
        "video stage": lambda: video_stage_quality(pipe, floor, windows, partners["video"], config),
        "video vs truth": lambda: video_vs_truth(pipe, data, config),
        "cost": lambda: generate_seconds(pipe, pairs[0], config),
    }
    raw_keys = {
        "sketch->psi": "stream",
        "whole pipeline": "whole_pipeline",
        "video stage": "video_stage",
        "video vs truth": "video_vs_truth",
    }
    rows: list[QualityRow] = []
    raw: dict[str, Any] = {}
    with torch.no_grad():
        for name in SECTIONS:
            if name not in sections:
                continue
            section_rows, raw[raw_keys.get(name, name)] = measurements[name]()
            rows += section_rows
            if name == "video stage":
                rows.append(G_NOT_MEASURED)
            lap(name)
    return {"rows": rows, "raw": raw, "pairing": pairing, "seconds": seconds, "config": asdict(config)}
