"""Writing uint8 RGB frames as an H.264 mp4 (the ffmpeg binary that imageio-ffmpeg bundles) or a GIF, atomically.

ffmpeg runs as a subprocess fed raw frames on stdin; its exit status and the size of what it wrote
are checked before the file is published, so a full disk or a failed encoder is an `OSError`
naming the file and ffmpeg's reason, never a 0-byte or truncated video under the final name.
"""

from __future__ import annotations

import errno
import os
import subprocess
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import PIL.Image

from smoke_video.atomic import atomic_path


CRF = 25  # x264 constant rate factor; imageio's default quality 5 maps to this


class VideoWriteError(OSError):
    """ffmpeg did not produce the video (e.g. the disk is full); `filename` is the target path."""


def ffmpeg_exe() -> str:
    """Path of imageio-ffmpeg's bundled ffmpeg (or $IMAGEIO_FFMPEG_EXE)."""
    return imageio_ffmpeg.get_ffmpeg_exe()


def even_frames(frames: np.ndarray) -> np.ndarray:
    """Check uint8 frames (F >= 1, H, W, 3) and edge-pad odd sides to even (yuv420p needs it)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or frames.shape[0] < 1:
        raise ValueError(f"write_mp4: expected uint8 frames (F >= 1, H, W, 3), got {frames.dtype} {frames.shape}")
    _, h, w, _ = frames.shape
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def encode_mp4(tmp: str | os.PathLike, frames: np.ndarray, fps: int, target: str | os.PathLike | None = None) -> None:
    """Run ffmpeg on uint8 frames (F, H, W, 3) -> `tmp`; raise VideoWriteError naming `target` (default `tmp`) on failure."""
    if not (isinstance(fps, (int, np.integer)) and not isinstance(fps, bool) and 1 <= fps <= 1000):
        raise ValueError(f"write_mp4: expected an integer fps in [1, 1000], got {fps!r}")
    frames = even_frames(frames)
    target = os.fspath(tmp if target is None else target)
    _, h, w, _ = frames.shape
    cmd = [
        ffmpeg_exe(),
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-vcodec",
        "rawvideo",
        "-s",
        f"{w}x{h}",
        "-pix_fmt",
        "rgb24",
        "-r",
        str(int(fps)),
        "-i",
        "-",
        "-an",
        "-vcodec",
        "libx264",
        "-pix_fmt",
        "yuv420p",
        "-crf",
        str(CRF),
        "-f",
        "mp4",
        os.fspath(tmp),
    ]
    try:
        proc = subprocess.run(cmd, input=np.ascontiguousarray(frames).tobytes(), capture_output=True)
    except OSError as err:  # ffmpeg missing or not executable
        raise VideoWriteError(err.errno, f"could not run ffmpeg ({err.strerror})", target) from None
    lines = [line for line in proc.stderr.decode("utf-8", "replace").splitlines() if line.strip()]
    size = Path(tmp).stat().st_size if Path(tmp).exists() else 0
    if proc.returncode != 0 or size == 0:
        reason = lines[-1].strip() if lines else f"exit status {proc.returncode}, {size} bytes written"
        code = errno.ENOSPC if "No space left" in reason else errno.EIO
        raise VideoWriteError(code, f"ffmpeg failed: {reason}", target)


def write_mp4(path: str | os.PathLike, frames: np.ndarray, fps: int) -> None:
    """Write frames (F, H, W, 3) uint8 to `path` atomically; odd sides are edge-padded to even."""
    frames = even_frames(frames)
    with atomic_path(path) as tmp:
        encode_mp4(tmp, frames, fps, path)


def write_gif(path: str | os.PathLike, frames: np.ndarray, fps: int) -> None:
    """Write frames (F, H, W, 3) uint8 to `path` as an endlessly looping GIF (PIL's adaptive palette).

    GIF delays are whole centiseconds, so 1 / fps is rounded to one (8 fps -> 120 ms).
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or frames.shape[0] < 1:
        raise ValueError(f"write_gif: expected uint8 frames (F >= 1, H, W, 3), got {frames.dtype} {frames.shape}")
    if fps < 1:
        raise ValueError(f"write_gif: expected fps >= 1, got {fps}")
    images = [PIL.Image.fromarray(frame) for frame in frames]
    with atomic_path(path) as tmp:
        images[0].save(
            tmp, format="GIF", save_all=True, append_images=images[1:], duration=10 * max(1, round(100 / fps)), loop=0
        )
