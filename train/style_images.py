"""A procedural style's training images: a handful of our own train renders, styled, with the style's caption.

`train_style_lora.py --procedural_style NAME --data DATA` writes them into its output folder (`style_images/`: PNGs
and a NAME.txt caption beside each, the `--images` layout) and trains on them; the frames are spread evenly over
the train split's stored frames (every scene's clip, early and late), so a handful covers thin first-frame smoke
and grown plumes, several looks (smoke colour, background). The validation frames come from the val split the same
way: `style_frames` returns the frames and their exact styled answers.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from smoke_video.atomic import atomic_write_text
from smoke_video.image_file import write_png
from smoke_video.image_range import unit_rgb
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.procedural_style import ProceduralStyle


SOURCES = "sources"  # the unstyled frames, same names, in a subfolder


def spread_frames(data: str | Path, split: str, n: int, first_frames: bool = False) -> list[np.ndarray]:
    """`n` stored frames (H, W, 3) float32 in [0, 1] spread evenly over the split (first frames of scenes only,
    with `first_frames`: what the style step sees at generation)."""
    if n < 1:
        raise ValueError(f"style frames: expected n >= 1, got {n}")
    window = {"sample_frames": 1, "sample_stride": 1, "window_step": 1}
    dataset = SmokeDataset(data, "video", split, **window)
    items = [i for i in range(len(dataset)) if not first_frames or dataset._items[i][1] == 0]
    if not items:
        raise ValueError(f"style frames: expected frames in the {split!r} split of {str(data)!r}, got none")
    picks = np.unique(np.linspace(0, len(items) - 1, num=min(n, len(items))).round().astype(int))
    return [unit_rgb(dataset[items[int(i)]]["video"][0]).permute(1, 2, 0).numpy() for i in picks]


def write_style_images(style: ProceduralStyle, data: str | Path, n: int, folder: str | Path) -> list[Path]:
    """`n` styled train frames as `folder/style_NNN.png` + `.txt` (the style's caption), their unstyled sources
    as `folder/sources/style_NNN.png`; returns the styled PNGs' paths.

    The folder is published whole (written as FOLDER.tmp, then renamed), so it holds every image or is absent."""
    folder = Path(folder)
    if folder.is_dir() and any(folder.glob("*.png")):  # a resumed run: the same deterministic images
        return sorted(folder.glob("*.png"))
    tmp = folder.with_name(folder.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    names = []
    (tmp / SOURCES).mkdir()
    for i, frame in enumerate(spread_frames(data, "train", n)):
        name = f"style_{i:03d}"
        write_png(tmp / f"{name}.png", style(frame))
        write_png(tmp / SOURCES / f"{name}.png", frame)  # its unstyled source (the paired objective's input)
        atomic_write_text(tmp / f"{name}.txt", style.caption + "\n")
        names.append(f"{name}.png")
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)
    return [folder / name for name in names]
