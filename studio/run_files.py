"""The files of one studio run, written atomically as each stage finishes: what the page offers for download.

RUN/sketch.png, RUN/erase_mask.png (if painted), RUN/psi.npy (physical ψ, image layout: usable as
`smoke-video simulate --guide-psi`), RUN/psi.png, RUN/masked_sketch.png, RUN/first_frame.png (with a style also
RUN/styled_first_frame.png, the frame the video starts from),
RUN/video.mp4, RUN/video.gif, RUN/settings.json; `simulate_psi` adds RUN/simulated/.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import time
from pathlib import Path

import numpy as np
import PIL.Image

from smoke_video.atomic import atomic_path, atomic_write_text
from smoke_video.image_file import to_uint8, write_png
from smoke_video.studio.stages import GenerationSettings, StageResult
from smoke_video.video_file import write_gif, write_mp4


def new_run_dir(root: str | os.PathLike) -> Path:
    """A fresh folder ROOT/YYYYmmdd-HHMMSS-xxxxxx for one run (unique across concurrent runs)."""
    root = Path(root)
    while True:
        path = root / f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            continue


def write_inputs(run_dir: Path, sketch: np.ndarray, erase_mask: np.ndarray | None) -> list[Path]:
    """The sketch (H, W, 4) RGBA uint8 as the pipeline reads it and the erase mask (H, W) uint8, as PNGs."""
    paths = [run_dir / "sketch.png"]
    with atomic_path(paths[0]) as tmp:
        PIL.Image.fromarray(sketch, mode="RGBA").save(tmp, format="PNG")
    if erase_mask is not None:
        paths.append(run_dir / "erase_mask.png")
        write_png(paths[-1], erase_mask)
    return paths


def write_stage(run_dir: Path, result: StageResult, fps: int) -> list[Path]:
    """The files of the stage that just finished (`result.stage`)."""
    if result.stage == "psi":
        psi_path = run_dir / "psi.npy"
        with atomic_path(psi_path) as tmp:
            np.save(tmp, result.psi.astype(np.float32))  # (H, W) physical ψ, image layout
        write_png(run_dir / "psi.png", result.psi_image)
        write_png(run_dir / "masked_sketch.png", result.masked_sketch)
        return [psi_path, run_dir / "psi.png", run_dir / "masked_sketch.png"]
    if result.stage == "first_frame":
        write_png(run_dir / "first_frame.png", result.first_frame)
        if result.styled_first_frame is None:
            return [run_dir / "first_frame.png"]
        write_png(run_dir / "styled_first_frame.png", result.styled_first_frame)
        return [run_dir / "first_frame.png", run_dir / "styled_first_frame.png"]
    if result.stage == "video":
        frames = to_uint8(result.frames)  # (F, H, W, 3)
        write_mp4(run_dir / "video.mp4", frames, fps)
        write_gif(run_dir / "video.gif", frames, fps)
        return [run_dir / "video.mp4", run_dir / "video.gif"]
    raise ValueError(f"write_stage: expected a stage in ('psi', 'first_frame', 'video'), got {result.stage!r}")


def write_settings(run_dir: Path, settings: GenerationSettings, pipeline: str, trained: bool, fps: int) -> Path:
    """RUN/settings.json: the page's settings, the pipeline and whether its weights are trained."""
    path = run_dir / "settings.json"
    record = {**dataclasses.asdict(settings), "fps": fps, "pipeline": pipeline, "trained_weights": trained}
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")
    return path
