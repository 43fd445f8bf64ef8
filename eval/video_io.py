"""Reading videos for evaluation (mp4, gif, .npz/.npy arrays, folders of frames) and matching them by name.

Every reader returns float32 RGB frames (F, H, W, 3) in [0, 1]. A video's name is its file stem
(or the folder's name for a folder of frames).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from smoke_video.checksum import sha256_named_files
from smoke_video.image_range import to_unit_range


VIDEO_SUFFIXES = (".mp4", ".gif", ".npz", ".npy", ".webm", ".avi", ".mov")
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")


@dataclass(frozen=True)
class VideoEntry:
    name: str  # match key: file stem or folder name
    path: Path  # file or folder of frames


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def frame_files(folder: Path) -> list[Path]:
    """Image files of a folder of frames, in natural order (frame2 before frame10)."""
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES), key=_natural_key
    )


def list_videos(directory: str | os.PathLike) -> dict[str, VideoEntry]:
    """Videos in a directory by name; raises ValueError if two entries share a name (e.g. a.mp4 and a.gif)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"expected a directory of videos, got {directory} (not a directory)")
    entries: dict[str, VideoEntry] = {}
    clashes: list[str] = []
    for path in sorted(directory.iterdir()):
        if path.name.startswith("."):
            continue
        if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
            name = path.stem
        elif path.is_dir() and frame_files(path):
            name = path.name
        else:
            continue
        if name in entries:
            clashes.append(f"{name} ({entries[name].path.name}, {path.name})")
        entries[name] = VideoEntry(name, path)
    if clashes:
        raise ValueError(f"{directory}: expected one video per name, got duplicates: {', '.join(clashes)}")
    return entries


def to_unit_rgb(array: np.ndarray, source: str) -> np.ndarray:
    """(F, H, W), (F, H, W, C) or (F, C, H, W) with C in {1, 3, 4} -> float32 (F, H, W, 3) (`image_range` rule)."""
    a = np.asarray(array)
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4:
        raise ValueError(f"{source}: expected video frames (F, H, W[, C]), got shape {a.shape}")
    if a.shape[-1] not in (1, 3, 4) and a.shape[1] in (1, 3, 4):
        a = np.moveaxis(a, 1, -1)  # (F, C, H, W) -> (F, H, W, C)
    if a.shape[-1] not in (1, 3, 4):
        raise ValueError(f"{source}: expected 1, 3 or 4 colour channels, got shape {a.shape}")
    a = to_unit_range(a, source)
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return np.ascontiguousarray(a[..., :3])


def _npz_array(path: Path) -> np.ndarray:
    with np.load(path, allow_pickle=False) as data:
        keys = list(data.keys())
        for key in ("video", "frames", "arr_0"):
            if key in data:
                return data[key]
        if len(keys) == 1:
            return data[keys[0]]
    raise ValueError(f"{path}: expected an array named 'video' (or a single array), got keys {keys}")


def read_video(path: str | os.PathLike) -> np.ndarray:
    """Frames (F, H, W, 3) float32 in [0, 1] of an mp4/gif/other imageio video, a .npz/.npy array, or a folder of frames."""
    path = Path(path)
    if path.is_dir():
        files = frame_files(path)
        if not files:
            raise ValueError(f"{path}: expected image frames ({', '.join(FRAME_SUFFIXES)}), found none")
        frames = [to_unit_rgb(iio.imread(f)[None], str(f))[0] for f in files]
        shapes = {f.shape for f in frames}
        if len(shapes) != 1:
            raise ValueError(f"{path}: expected frames of one size, got sizes {sorted(s[:2] for s in shapes)}")
        return np.stack(frames)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return to_unit_rgb(_npz_array(path), str(path))
    if suffix == ".npy":
        return to_unit_rgb(np.load(path, allow_pickle=False), str(path))
    if suffix == ".gif":
        frames = iio.imread(path, index=None, mode="RGB")
    else:
        frames = iio.imread(path, index=None)
    return to_unit_rgb(frames, str(path))


def content_digest(path: str | os.PathLike) -> str:
    """sha256 of a video file's (name, bytes), or of a frame folder's (name, bytes) pairs in order."""
    path = Path(path)
    return sha256_named_files(frame_files(path) if path.is_dir() else [path])


def read_psi(path: str | os.PathLike) -> np.ndarray:
    """A stream function (F, H, W) or (H, W) float from .npy or .npz (key 'psi' or a single array), image layout."""
    path = Path(path)
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as data:
            keys = list(data.keys())
            if "psi" in data:
                psi = data["psi"]
            elif len(keys) == 1:
                psi = data[keys[0]]
            else:
                raise ValueError(f"{path}: expected an array named 'psi' (or a single array), got keys {keys}")
    else:
        psi = np.load(path, allow_pickle=False)
    psi = np.asarray(psi)
    if psi.ndim == 2:
        psi = psi[None]
    if psi.ndim != 3 or not np.issubdtype(psi.dtype, np.floating) or not np.all(np.isfinite(psi)):
        raise ValueError(
            f"{path}: expected a finite float stream function (F, H, W) or (H, W), got {psi.dtype} {psi.shape}"
        )
    return psi.astype(np.float32)


def list_psi(directory: str | os.PathLike) -> dict[str, Path]:
    """ψ files (.npy/.npz) in a directory, by stem."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"expected a directory of psi files, got {directory} (not a directory)")
    out: dict[str, Path] = {}
    for p in sorted(directory.iterdir()):
        if p.is_file() and p.suffix.lower() in (".npy", ".npz") and not p.name.startswith("."):
            if p.stem in out:
                raise ValueError(f"{directory}: expected one psi file per name, got {out[p.stem].name} and {p.name}")
            out[p.stem] = p
    return out
