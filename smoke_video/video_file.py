"""Writing uint8 RGB frames as an H.264 mp4, atomically (imageio + its bundled ffmpeg)."""

from __future__ import annotations

import os

import imageio.v2 as imageio
import numpy as np

from smoke_video.atomic import atomic_path


def write_mp4(path: str | os.PathLike, frames: np.ndarray, fps: int) -> None:
    """Write frames (F, H, W, 3) uint8 to `path`; odd sides are edge-padded to even (yuv420p needs it)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or frames.shape[0] < 1:
        raise ValueError(f"write_mp4: expected uint8 frames (F >= 1, H, W, 3), got {frames.dtype} {frames.shape}")
    _, h, w, _ = frames.shape
    frames = np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    with atomic_path(path) as tmp:
        writer = imageio.get_writer(
            tmp, fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error"
        )
        try:
            for frame in frames:
                writer.append_data(frame)
        finally:
            writer.close()
