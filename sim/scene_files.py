"""On-disk format of one dataset scene: deterministic, atomically written files with sha256 checksums.

A scene directory `scenes/s{index:05d}/` holds (F = stored clip frames, H x W pixels):
- `rgb.zip`: F PNG members `00000.png`..., the rendered smoke frames, uint8 RGB.
- `sketch.zip`, `masked_sketch.zip`: F single-channel uint8 PNGs each (255 = stroke, 0 = background).
- `psi.npy`: (F, H, W) float16 psi / psi_scale[f], so values lie in [-1, 1] (memory-mappable).
- `psi_scale.npy`: (F,) float32, max |psi| of each frame: psi = psi.npy[f] * psi_scale[f].
- `scene.json`: seed, parameters, prompt, pair frames, checksums of the files above; written last,
  so its presence marks a complete scene.

Zips are ZIP_STORED (PNG is already deflated) with fixed timestamps and attributes, and every
file goes through `smoke_video.atomic`, so the same seed gives byte-identical files and a kill
never leaves a half-written one.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from smoke_video.atomic import atomic_path
from smoke_video.checksum import sha256_file


FORMAT_VERSION = 2  # 2: psi at the pixels' top-left corner nodes (1: averaged to pixel centres)
IMAGE_ARCHIVES = ("rgb.zip", "sketch.zip", "masked_sketch.zip")
ARRAY_FILES = ("psi.npy", "psi_scale.npy")
SCENE_JSON = "scene.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member timestamp: zip headers carry no build time


def write_text(path: Path, text: str) -> None:
    """Atomically write UTF-8 text."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(text.encode("utf-8"))


def scene_name(index: int) -> str:
    """Directory name of scene `index`."""
    return f"s{index:05d}"


def member_name(frame: int) -> str:
    """Zip member name of stored frame `frame` (0-based within the clip)."""
    return f"{frame:05d}.png"


def encode_png(image: np.ndarray, level: int = 3) -> bytes:
    """PNG bytes of a uint8 image (H, W) or RGB (H, W, 3); deterministic (OpenCV writes no timestamps)."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"encode_png: expected uint8 (H, W) or (H, W, 3), got {image.dtype} {image.shape}")
    bgr = image[..., ::-1] if image.ndim == 3 else image  # OpenCV stores BGR
    # No PNG row filter: on these images (flat backgrounds, strokes) it costs time and saves nothing;
    # run-length zlib suits the sparse sketches (both measured: about 2x faster than the defaults).
    strategy = cv2.IMWRITE_PNG_STRATEGY_RLE if image.ndim == 2 else cv2.IMWRITE_PNG_STRATEGY_DEFAULT
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level), cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr), [*params, cv2.IMWRITE_PNG_STRATEGY, strategy])
    if not ok:
        raise RuntimeError(f"encode_png: OpenCV failed to encode an image of shape {image.shape}")
    return buf.tobytes()


def decode_png(data: bytes, rgb: bool) -> np.ndarray:
    """Inverse of `encode_png`: uint8 (H, W, 3) RGB when `rgb`, else (H, W)."""
    flag = cv2.IMREAD_COLOR if rgb else cv2.IMREAD_GRAYSCALE
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if image is None:
        raise ValueError("decode_png: not a PNG image")
    return np.ascontiguousarray(image[..., ::-1]) if rgb else image


def write_png_zip(path: Path, pngs: Sequence[bytes]) -> None:
    """Atomically write PNG byte strings as members 00000.png, ... of a deterministic ZIP_STORED archive."""
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as zf:
            for i, data in enumerate(pngs):
                info = zipfile.ZipInfo(member_name(i), date_time=_ZIP_DATE)
                info.external_attr = 0o644 << 16
                info.create_system = 3
                zf.writestr(info, data)


def write_npy(path: Path, array: np.ndarray) -> None:
    """Atomically write one array as .npy (the header holds only dtype, order and shape: deterministic)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def write_npz_to(path: Path, arrays: dict[str, np.ndarray], compress: bool = True) -> None:
    """Write a deterministic .npz straight to `path` (a temporary of `atomic_path` / `atomic_paths`)."""
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", compression=method, allowZip64=True) as zf:
        for key, value in arrays.items():
            buf = io.BytesIO()
            np.save(buf, np.ascontiguousarray(value), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            info.create_system = 3
            info.compress_type = method
            zf.writestr(info, buf.getvalue())


def read_npy(path: Path, mmap: bool = False) -> np.ndarray:
    """One .npy array (memory-mapped with `mmap`); a missing, truncated or pickled file is a ValueError naming it."""
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"{path}: expected a .npy array, got no file") from None
    except (OSError, ValueError, EOFError) as err:
        raise ValueError(f"{path}: expected a .npy array, got an unreadable file ({err})") from None


def file_record(path: Path) -> dict[str, Any]:
    """{'sha256': ..., 'bytes': ...} of a written file."""
    return {"sha256": sha256_file(path), "bytes": path.stat().st_size}


def dumps(obj: Any) -> str:
    """Canonical JSON (sorted keys) so that equal content gives equal bytes."""
    return json.dumps(obj, sort_keys=True, indent=1) + "\n"


def write_scene_json(scene_dir: Path, meta: dict[str, Any]) -> None:
    """Write scene.json last; its presence marks the scene complete."""
    write_text(scene_dir / SCENE_JSON, dumps(meta))


def read_scene_json(scene_dir: Path, verify: bool = False) -> dict[str, Any] | None:
    """The scene's metadata, or None if the scene is incomplete: no scene.json, or a listed file missing or
    resized (or, with `verify`, whose sha256 differs)."""
    path = scene_dir / SCENE_JSON
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    for name, record in meta.get("files", {}).items():
        f = scene_dir / name
        if not f.is_file() or f.stat().st_size != record["bytes"]:
            return None
        if verify and sha256_file(f) != record["sha256"]:
            return None
    return meta


def remove_stale_temporaries(directory: Path, targets: Sequence[str]) -> None:
    """Delete the hidden temporaries `.{target}.*` that `atomic_path` leaves when a process is killed mid-write."""
    if directory.is_dir():
        for f in directory.iterdir():
            if f.is_file() and any(f.name.startswith(f".{t}.") for t in targets):
                f.unlink()


SCENE_FILES = (*IMAGE_ARCHIVES, *ARRAY_FILES, SCENE_JSON)


class PngArchive:
    """Random access to the frames of one `*.zip` image archive (opened lazily, one handle per process)."""

    def __init__(self, path: Path, rgb: bool) -> None:
        self.path = Path(path)
        self.rgb = rgb
        self._zip: zipfile.ZipFile | None = None

    def __len__(self) -> int:
        return len(self._open().namelist())

    def _open(self) -> zipfile.ZipFile:
        if self._zip is None:
            try:
                self._zip = zipfile.ZipFile(self.path, "r")
            except (OSError, zipfile.BadZipFile) as err:
                raise ValueError(
                    f"{self.path}: expected a zip of PNG frames, got an unreadable file ({err})"
                ) from None
        return self._zip

    def frame(self, index: int) -> np.ndarray:
        """Stored frame `index` as uint8 (H, W, 3) or (H, W); a damaged archive is a ValueError naming file and member."""
        name = member_name(index)
        try:
            return decode_png(self._open().read(name), self.rgb)
        except (KeyError, OSError, EOFError, zipfile.BadZipFile, zlib.error, ValueError) as err:
            if isinstance(err, ValueError) and str(err).startswith(str(self.path)):
                raise
            reason = f"no member {name}" if isinstance(err, KeyError) else str(err)
            raise ValueError(f"{self.path}: frame {index} ({name}): expected a stored PNG, got {reason}") from None

    def close(self) -> None:
        """Close the file handle (the next `frame` reopens it)."""
        if self._zip is not None:
            self._zip.close()
            self._zip = None

    def __getstate__(self) -> dict[str, Any]:  # DataLoader workers reopen their own handle
        return {"path": self.path, "rgb": self.rgb, "_zip": None}
