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
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline


# G needs the training objective's fixed-noise loss; it belongs to train/ and is not re-implemented here.
G_NOT_MEASURED = QualityRow(
    "motion control: G = loss(own ψ) / loss(other clip's ψ), t ∈ {750, 850, 950}",
    None,
    target="≤ 0.90",
    note="not measured by this run (a training signal on the val split): the OMCM stage logs it; re-evaluate a "
    "video-stage folder with `python -m smoke_video.train.motion_control_gain --pipeline F --data D`",
)


def evaluate_pipeline(
    pipe: SmokeVideoPipeline,
    data: str | Path,
    config: QualityConfig = QualityConfig(),
    floor: SmokeVideoPipeline | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """Every measurement of `pipeline_quality` on `config.split` of the dataset at `data`.

    `floor` defaults to `random_weights_like(pipe, config.floor_seed)`. `log(message)` reports progress.
    Returns {"rows": [QualityRow], "raw": per-sample values, "pairing": samples / scenes / same-scene partners per
    sample kind, "seconds": wall time per section, "config": the QualityConfig}.
    """
    if not config.seeds:
        raise ValueError("evaluate_pipeline: expected at least one seed, got none")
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

    rows: list[QualityRow] = []
    raw: dict[str, Any] = {}
    with torch.no_grad():
        stream_rows, raw["stream"] = stream_quality(pipe, floor, psi_samples, partners["sketch_to_psi"], config)
        lap("sketch->psi")
        ae_rows, raw["autoencoders"] = autoencoder_quality(
            pipe,
            floor,
            psi_samples,
            partners["sketch_to_psi"],
            torch.stack([w["first_frame"] for w in windows]),
            partners["video"],
            torch.stack([p["masked_sketch"] for p in pairs]),
        )
        lap("autoencoders")
        whole_rows, raw["whole_pipeline"] = whole_pipeline_quality(
            pipe, floor, pairs, partners["masked_sketch_to_frame"], config
        )
        lap("whole pipeline")
        video_rows, raw["video_stage"] = video_stage_quality(pipe, floor, windows, partners["video"], config)
        lap("video stage")
        cost_rows, raw["cost"] = generate_seconds(pipe, pairs[0], config)
        lap("cost")
    rows = stream_rows + ae_rows + whole_rows + video_rows + [G_NOT_MEASURED] + cost_rows
    return {"rows": rows, "raw": raw, "pairing": pairing, "seconds": seconds, "config": asdict(config)}
