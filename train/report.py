"""The recipe's report: loss curves (PNG), each stage's last validation (markdown + JSON), and test-split samples
of the assembled pipeline as a contact sheet (sketch | ψ image | first frame | frames) and an mp4.

Everything is read from what the stages wrote (`train_log.jsonl`, `validation.jsonl`, `final/training.json`); the
samples are generated with fixed seeds from the dataset's test split, so a rerun gives the same report.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from smoke_video.atomic import atomic_write_text
from smoke_video.contact_sheet import contact_sheet, write_png
from smoke_video.image_range import from_signed


REPORT_DIR = "report"


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Lines of a JSONL file (a missing file is empty; a torn last line from a kill is skipped)."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def loss_curve_panel(
    name: str, steps: list[float], losses: list[float], size: tuple[int, int] = (320, 200)
) -> Image.Image:
    """One panel: log10(loss) against optimizer step, with a moving average, min/max written on the axis."""
    w, h = size
    panel = Image.new("RGB", size, (255, 255, 255))
    draw = ImageDraw.Draw(panel)
    draw.text((4, 2), name, fill=(0, 0, 0))
    pts = [(s, math.log10(v)) for s, v in zip(steps, losses) if v > 0 and math.isfinite(v)]
    if len(pts) < 2:
        draw.text((4, h // 2), "no loss logged", fill=(128, 0, 0))
        return panel
    xs, ys = np.array([p[0] for p in pts]), np.array([p[1] for p in pts])
    k = max(1, len(ys) // 50)
    smooth = np.convolve(ys, np.ones(k) / k, mode="valid")
    x0, x1, y0, y1 = xs.min(), max(xs.max(), xs.min() + 1), ys.min(), max(ys.max(), ys.min() + 1e-6)
    left, top, right, bottom = 40, 16, w - 6, h - 14

    def to_px(x: float, y: float) -> tuple[float, float]:
        return left + (x - x0) / (x1 - x0) * (right - left), bottom - (y - y0) / (y1 - y0) * (bottom - top)

    draw.rectangle((left, top, right, bottom), outline=(180, 180, 180))
    draw.line([to_px(x, y) for x, y in zip(xs, ys)], fill=(170, 200, 240), width=1)
    draw.line([to_px(x, y) for x, y in zip(xs[k - 1 :], smooth)], fill=(20, 60, 160), width=2)
    draw.text((2, top), f"{10**y1:.2g}", fill=(0, 0, 0))
    draw.text((2, bottom - 10), f"{10**y0:.2g}", fill=(0, 0, 0))
    draw.text((left, bottom + 2), f"step {int(x0)}", fill=(0, 0, 0))
    draw.text((right - 60, bottom + 2), f"{int(xs.max())}", fill=(0, 0, 0))
    return panel


def loss_curves(out: Path, stages: list[str], columns: int = 3) -> np.ndarray:
    """All stages' loss curves in one grid image (from `OUT/<stage>/train_log.jsonl`)."""
    panels = []
    for name in stages:
        rows = read_jsonl(out / name / "train_log.jsonl")
        panels.append(
            loss_curve_panel(
                name, [r.get("step", i) for i, r in enumerate(rows)], [r["loss"] for r in rows if "loss" in r]
            )
        )
    n_rows = math.ceil(len(panels) / columns)
    pw, ph = panels[0].size
    grid = Image.new("RGB", (columns * pw, n_rows * ph), (255, 255, 255))
    for i, panel in enumerate(panels):
        grid.paste(panel, ((i % columns) * pw, (i // columns) * ph))
    return np.asarray(grid)


def pick_test_samples(data: Path, n: int, split: str = "test") -> list[dict[str, Any]]:
    """`n` sketch / prompt / first-frame pairs from different scenes of `split` (the first pair of each scene)."""
    from smoke_video.sim.dataset_reader import SmokeDataset

    dataset = SmokeDataset(data, "masked_sketch_to_frame", split=split)
    picked, seen = [], set()
    for i in range(len(dataset)):
        sample = dataset[i]
        if sample["scene"] in seen:
            continue
        seen.add(sample["scene"])
        picked.append(sample)
        if len(picked) == n:
            break
    if not picked:
        raise ValueError(f"report: expected scenes in the {split!r} split of {data}, got none")
    return picked


def sample_sheet(
    pipe, samples: list[dict[str, Any]], num_frames: int, steps: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(contact sheet, mp4 frames): one row per sample, sketch | ψ image | first frame | 5 frames | ground truth."""
    import torch

    rows, videos = [], []
    for i, sample in enumerate(samples):
        sketch = sample["sketch"][0].numpy()  # (H, W) in [0, 1], strokes 1
        result = pipe(
            sketch,
            sample["prompt"],
            num_frames=num_frames,
            num_inference_steps=steps,
            generator=torch.Generator().manual_seed(seed + i),
            output_type="np",
        )
        frames = np.asarray(result.frames[0])  # (F, H, W, 3) in [0, 1]
        picks = np.linspace(0, len(frames) - 1, 5).round().astype(int)
        truth = from_signed(sample["first_frame"].permute(1, 2, 0).numpy())
        rows.append([1.0 - sketch, result.psi_image[0], result.first_frame[0], *frames[picks], truth])
        videos.append(frames)
    labels = ["sketch", "psi image", "first frame", *[f"frame {p}" for p in picks], "data frame"]
    sheet = contact_sheet(rows, labels, cell=96)
    tiled = np.concatenate(videos, axis=2)  # (F, H, n * W, 3): the samples side by side
    return sheet, np.round(np.clip(tiled, 0, 1) * 255).astype(np.uint8)


def write_report(
    recipe, data: Path, out: Path, pipeline_dir: Path, n_samples: int = 4, num_frames: int = 16, steps: int = 25
) -> Path:
    """Write `OUT/report/` (skipped when `report.md` exists and is newer than the pipeline folder's
    `model_index.json`): report.md, report.json, loss_curves.png, samples.*"""
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
    from smoke_video.train.assemble import is_current, metrics_table, stage_facts
    from smoke_video.train.recipe import read_walls
    from smoke_video.video_file import write_mp4

    report = out / REPORT_DIR
    if is_current(report / "report.md", [pipeline_dir / "model_index.json"]):
        return report
    report.mkdir(parents=True, exist_ok=True)
    stages = recipe.order()
    write_png(report / "loss_curves.png", loss_curves(out, stages))
    pipe = SmokeVideoPipeline.from_pretrained(pipeline_dir)
    pipe.set_progress_bar_config(disable=True)
    sheet, video = sample_sheet(pipe, pick_test_samples(data, n_samples), num_frames, steps)
    write_png(report / "samples.png", sheet)
    write_mp4(report / "samples.mp4", video, fps=8)
    facts = stage_facts(out, recipe)
    walls = read_walls(out)
    summary = {"recipe": recipe.name, "stages": facts, "stage_wall_seconds": walls, "pipeline": str(pipeline_dir)}
    atomic_write_text(report / "report.json", json.dumps(summary, indent=1, sort_keys=True) + "\n")
    md = [
        f"# Training report: recipe `{recipe.name}`",
        "",
        f"Pipeline: `{pipeline_dir}`. Wall seconds per stage run (summed over resumed runs): {walls}.",
        "",
        *metrics_table(facts),
        "",
        "![loss curves](loss_curves.png)",
        "",
        f"Test-split samples ({n_samples} sketches, {num_frames} frames, {steps} steps, seeds 0..{n_samples - 1}):",
        "",
        "![samples](samples.png)",
        "",
        "Video: `samples.mp4` (the samples side by side).",
        "",
    ]
    atomic_write_text(report / "report.md", "\n".join(md))
    return report
