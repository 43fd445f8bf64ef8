"""Reading videos for evaluation and matching them by name: video files, frame folders, and our own tools' outputs.

Every reader returns float32 RGB frames (F, H, W, 3) in [0, 1]. An entry of a directory is:
- a video file (mp4, gif, webm, avi, mov), a `.npz`/`.npy` array (a `.npz` may name it `video`, `frames` or
  `rgb`, so `simulate`'s fields.npz reads as its smoke frames), or a `.zip` of PNG frames (a dataset's rgb.zip);
- a folder of frames (png, jpg, ...), named by the folder;
- a folder written by our tools, named by the folder: a dataset scene (`rgb.zip`: its stored smoke frames),
  a `generate` output (`video.mp4`), a `simulate` output (`fields.npz`'s `rgb`, else the smoke panel, the left
  third, of `preview.mp4`).
A dataset root (config.json + manifest.jsonl) lists the scenes of one split, named by scene (s00042). ψ comes
from `.npy`/`.npz` files by stem or from the same folders (a scene's psi.npy x psi_scale.npy, a generate
output's psi.npy, a simulate output's fields.npz `psi`).
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import imageio.v3 as iio
import numpy as np

from smoke_video.checksum import sha256_named_files
from smoke_video.image_range import to_unit_range
from smoke_video.sim.dataset_reader import is_dataset, read_manifest
from smoke_video.sim.scene_files import read_npy


VIDEO_SUFFIXES = (".mp4", ".gif", ".npz", ".npy", ".webm", ".avi", ".mov", ".zip")
FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
FOLDER_KINDS = ("scene", "generate", "simulate", "frames")


@dataclass(frozen=True)
class VideoEntry:
    name: str  # match key: file stem or folder name
    path: Path  # file or folder


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def frame_files(folder: Path) -> list[Path]:
    """Image files of a folder of frames, in natural order (frame2 before frame10)."""
    return sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES), key=_natural_key
    )


def folder_kind(folder: Path) -> str | None:
    """What a folder holds: 'scene' (dataset scene), 'generate' / 'simulate' (those commands' outputs),
    'frames' (image files), or None."""
    if not folder.is_dir():
        return None
    if (folder / "rgb.zip").is_file() and (folder / "scene.json").is_file():
        return "scene"
    if (folder / "video.mp4").is_file() and (folder / "generate.json").is_file():
        return "generate"
    if (folder / "scene.json").is_file() and ((folder / "fields.npz").is_file() or (folder / "preview.mp4").is_file()):
        return "simulate"
    return "frames" if frame_files(folder) else None


def _dataset_entries(directory: Path, split: str | None) -> dict[str, VideoEntry]:
    if split is None:
        raise ValueError(f"{directory}: a dataset: expected a split to read (train, val or test), got none")
    return {
        e["scene"]: VideoEntry(e["scene"], directory / "scenes" / e["scene"]) for e in read_manifest(directory, split)
    }


def list_videos(directory: str | os.PathLike, split: str | None = None) -> dict[str, VideoEntry]:
    """Videos in a directory (or the `split` scenes of a dataset) by name; two entries of one name are a ValueError."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"expected a directory of videos, got {directory} (not a directory)")
    if is_dataset(directory):
        return _dataset_entries(directory, split)
    entries: dict[str, VideoEntry] = {}
    clashes: list[str] = []
    for path in sorted(directory.iterdir()):
        if path.name.startswith("."):
            continue
        if path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
            name = path.stem
        elif folder_kind(path) is not None:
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
    with load_array(path) as data:
        keys = list(data.keys())
        for key in ("video", "frames", "rgb", "arr_0"):
            if key in data:
                return data[key]
        if len(keys) == 1:
            return data[keys[0]]
    raise ValueError(f"{path}: expected an array named 'video' or 'rgb' (or a single array), got keys {keys}")


def _png_zip(path: Path) -> np.ndarray:
    """The frames of a zip of PNGs (a dataset's rgb.zip), in member order, as uint8 RGB (F, H, W, 3)."""
    with zipfile.ZipFile(path) as zf:
        names = sorted((n for n in zf.namelist() if n.lower().endswith(".png")), key=lambda n: _natural_key(Path(n)))
        if not names:
            raise ValueError(f"{path}: expected a zip of PNG frames, got no .png members")
        frames = []
        for name in names:
            image = cv2.imdecode(np.frombuffer(zf.read(name), np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"{path}: member {name}: expected a PNG image, got undecodable bytes")
            frames.append(image[..., ::-1])
    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"{path}: expected frames of one size, got sizes {sorted(shapes)}")
    return np.stack(frames)


def preview_panel(frames: np.ndarray, scene_json: Path) -> np.ndarray:
    """The smoke panel of a `simulate` preview (smoke | psi | sketch side by side): the left third, unpadded."""
    height, width = frames.shape[1], frames.shape[2] // 3
    try:
        params = json.loads(scene_json.read_text(encoding="utf-8")).get("sim_params", {})
        height, width = int(params.get("height", height)), int(params.get("width", width))
    except (OSError, ValueError, AttributeError):
        pass  # the frame size still gives the panel (odd sides were padded by one pixel)
    return frames[:, :height, :width]


def first_line(err: BaseException) -> str:
    """The first line of an exception's message (ffmpeg appends its whole banner), at most 200 characters."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return (lines[0][:200] if lines else "") or type(err).__name__


def load_array(path: Path) -> np.ndarray | np.lib.npyio.NpzFile:
    """`np.load` without pickles; anything that is not a .npy/.npz is a ValueError naming the file."""
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        with open(path, "rb") as fh:
            head = fh.read(8)
        kind = "a PNG image" if head.startswith(b"\x89PNG") else "an empty file" if not head else str(err)
        raise ValueError(f"{path}: expected a .npy/.npz array, got {' '.join(kind.split())}") from None


def _read_file(path: Path) -> np.ndarray:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _npz_array(path)
    if suffix == ".npy":
        return load_array(path)
    if suffix == ".zip":
        return _png_zip(path)
    if suffix == ".gif":
        return iio.imread(path, index=None, mode="RGB")
    frames = iio.imread(path, index=None)
    if path.name == "preview.mp4" and (path.parent / "scene.json").is_file():
        frames = preview_panel(np.asarray(frames), path.parent / "scene.json")
    return frames


def video_file(path: str | os.PathLike) -> Path | None:
    """The one file a folder entry's frames come from (None for a plain file or a folder of frames)."""
    path = Path(path)
    kind = folder_kind(path)
    if kind == "scene":
        return path / "rgb.zip"
    if kind == "generate":
        return path / "video.mp4"
    if kind == "simulate":
        return path / "fields.npz" if (path / "fields.npz").is_file() else path / "preview.mp4"
    return None


def read_video(path: str | os.PathLike) -> np.ndarray:
    """Frames (F, H, W, 3) float32 in [0, 1] of any entry `list_videos` lists; an unreadable one is a ValueError naming it."""
    path = Path(path)
    source = video_file(path)
    if path.is_dir() and source is None:
        files = frame_files(path)
        if not files:
            raise ValueError(f"{path}: expected image frames ({', '.join(FRAME_SUFFIXES)}), found none")
        try:
            frames = [to_unit_rgb(iio.imread(f)[None], str(f))[0] for f in files]
        except ValueError:
            raise
        except Exception as err:  # a broken image file: name it
            raise ValueError(f"{path}: expected readable image frames, got {first_line(err)}") from None
        shapes = {f.shape for f in frames}
        if len(shapes) != 1:
            raise ValueError(f"{path}: expected frames of one size, got sizes {sorted(s[:2] for s in shapes)}")
        return np.stack(frames)
    source = source or path
    try:
        frames = _read_file(source)
    except ValueError:
        raise
    except Exception as err:  # imageio/ffmpeg/zip/npy readers raise many types: one line naming the file
        reason = first_line(err)
        raise ValueError(f"{source}: expected a readable video, got an unreadable file ({reason})") from None
    return to_unit_rgb(frames, str(source))


def content_digest(path: str | os.PathLike) -> str:
    """sha256 of the bytes a video is read from (a frame folder's (name, bytes) pairs in order)."""
    path = Path(path)
    source = video_file(path)
    return sha256_named_files([source] if source is not None else frame_files(path) if path.is_dir() else [path])


def _psi_array(path: Path) -> np.ndarray:
    kind = folder_kind(path)
    if kind == "scene":  # stored as psi / scale per frame
        unit, scale = read_npy(path / "psi.npy"), read_npy(path / "psi_scale.npy")
        if unit.ndim != 3 or scale.shape != unit.shape[:1]:
            raise ValueError(
                f"{path}: expected psi.npy (F, H, W) and psi_scale.npy (F,), got {unit.shape}, {scale.shape}"
            )
        return unit.astype(np.float32) * scale.astype(np.float32)[:, None, None]
    if kind == "generate":
        return load_array(path / "psi.npy")
    if kind == "simulate":
        path = path / "fields.npz"
    if path.suffix.lower() == ".npz":
        with load_array(path) as data:
            keys = list(data.keys())
            if "psi" in data:
                return data["psi"]
            if len(keys) == 1:
                return data[keys[0]]
            raise ValueError(f"{path}: expected an array named 'psi' (or a single array), got keys {keys}")
    return load_array(path)


def read_psi(path: str | os.PathLike) -> np.ndarray:
    """A stream function (F, H, W) or (H, W) float (image layout) of any entry `list_psi` lists, as (F, H, W) float32."""
    path = Path(path)
    try:
        psi = np.asarray(_psi_array(path))
    except ValueError:
        raise
    except Exception as err:  # a PNG renamed .npy, a truncated file, ...
        reason = first_line(err)
        raise ValueError(f"{path}: expected a .npy/.npz stream function, got an unreadable file ({reason})") from None
    if psi.ndim == 2:
        psi = psi[None]
    if psi.ndim != 3 or not np.issubdtype(psi.dtype, np.floating) or not np.all(np.isfinite(psi)):
        raise ValueError(
            f"{path}: expected a finite float stream function (F, H, W) or (H, W), got {psi.dtype} {psi.shape}"
        )
    return psi.astype(np.float32)


def list_psi(directory: str | os.PathLike, split: str | None = None) -> dict[str, Path]:
    """ψ sources in a directory by name: .npy/.npz files by stem, our tools' folders by name; a dataset's split scenes."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"expected a directory of psi files, got {directory} (not a directory)")
    if is_dataset(directory):
        return {name: entry.path for name, entry in _dataset_entries(directory, split).items()}
    out: dict[str, Path] = {}
    for p in sorted(directory.iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_file() and p.suffix.lower() in (".npy", ".npz"):
            name = p.stem
        elif folder_kind(p) in ("scene", "generate", "simulate"):
            name = p.name
        else:
            continue
        if name in out:
            raise ValueError(f"{directory}: expected one psi file per name, got {out[name].name} and {p.name}")
        out[name] = p
    return out
