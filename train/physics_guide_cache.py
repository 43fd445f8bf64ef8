"""The physics guide of every training clip, simulated once and kept on disk beside the run.

Simulating a clip's guide (`sim.video_guide`, about a second at 64²) on every visit would make each training step
several times slower than the U-Net's own step; a clip's guide depends only on its first frame, its ψ and the guide's
settings, so it is computed the first time the clip is read and stored as a uint8 PNG-like array (`.npy`, written
atomically) under `<output_dir>/physics_guide/<settings hash>/`. A resumed run, or a second run with the same settings,
reads them back; other settings get another folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from smoke_video.atomic import atomic_write_bytes, atomic_write_text
from smoke_video.image_range import unit_rgb
from smoke_video.sim.video_guide import PhysicsGuideSettings
from smoke_video.train.video_batch import physics_guide_video


CACHE_FOLDER = "physics_guide"


def settings_key(settings: PhysicsGuideSettings, num_frames: int) -> str:
    """A short stable name for one set of guide settings and clip length (the cache's sub-folder)."""
    text = json.dumps({**settings.to_dict(), "num_frames": num_frames}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class PhysicsGuideCache(Dataset):
    """A "video" dataset whose samples also carry `guide` (F, 3, H, W) in [-1, 1]: the clip's physics guide."""

    def __init__(self, base: Dataset, settings: PhysicsGuideSettings, folder: str | os.PathLike, num_frames: int):
        self.base, self.settings, self.num_frames = base, settings, int(num_frames)
        self.folder = Path(folder) / CACHE_FOLDER / settings_key(settings, self.num_frames)
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            self.folder / "settings.json", json.dumps({**settings.to_dict(), "num_frames": self.num_frames}, indent=1)
        )

    def __len__(self) -> int:
        return len(self.base)

    def _path(self, sample: dict[str, Any]) -> Path:
        return self.folder / f"{sample['scene']}-{int(sample['frame']):05d}.npy"

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.base[index]
        path = self._path(sample)
        frames = None
        if path.exists():
            try:
                frames = np.load(path)
            except (OSError, ValueError):
                frames = None  # a damaged cache file is simulated again
            if frames is not None and frames.shape[0] != self.num_frames:
                frames = None
        if frames is None:
            video = physics_guide_video(
                sample["first_frame"][None], sample["psi"][:1, 0], self.num_frames, self.settings
            )
            frames = np.clip(np.round(unit_rgb(video[0]).permute(0, 2, 3, 1).numpy() * 255.0), 0, 255)
            frames = frames.astype(np.uint8)  # (F, H, W, 3)
            atomic_write_bytes(path, _npy_bytes(frames))
        guide = torch.from_numpy(frames.astype(np.float32) / 127.5 - 1.0).permute(0, 3, 1, 2)  # (F, 3, H, W)
        return {**sample, "guide": guide}


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()
