"""`torch.utils.data.Dataset` over a built dataset, serving the three sample kinds of Dissertation Sec. 7.1.

Conventions (H x W pixels, channels first, row 0 = top, all float32):
- sketches are in [0, 1], strokes 1 on background 0 (as `smoke_video.pipelines.sketch_input`);
- RGB frames and psi images are in [-1, 1] (diffusers' image convention);
- `psi` is the physical stream function (velocity x cells; with y up u = dpsi/dy, v = -dpsi/dx).
  `SmokeDataset.psi_abs_max` is max |psi| over the split, a dataset-wide normalisation scale.

Kinds:
- "sketch_to_psi" — one sample per stored frame (the stream function generator, Fig. 7.6):
  `sketch` (1, H, W); `psi` (1, H, W); `psi_image` (3, H, W), the rainbow colormap of psi
  (red = +, blue = -) normalised by the frame's own max |psi| (`psi_to_condition_rgb`, the rule the
  pipelines use too); `psi_scale` () that max.
- "masked_sketch_to_frame" — one sample per sketch / first-frame pair (`pairs_per_scene` per
  scene, Sec. 7.1.2): `masked_sketch` (1, H, W), `sketch` (1, H, W), `first_frame` (3, H, W) the render.
- "video" — `sample_frames` frames every `sample_stride` stored frames (AnimateDiff + OMCM, eq. 7.1):
  `video` (F, 3, H, W); `first_frame` (3, H, W) = video[0]; `psi` (F, 1, H, W); `psi_image`
  (F, 3, H, W), each frame colormapped by its own max |psi| (`psi_to_condition_rgb`: the OMCM's one rule
  for training and inference); `psi_scale` (F,) those maxima; `sketch` (F, 1, H, W) the streamline
  sketch of each frame (the condition of the sketch-adapter baseline).

Every sample also has `prompt` (str), `scene` (str) and `frame` (int, the stored clip frame of the
sample's first frame). The default collate turns strings into lists and ints into tensors.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from smoke_video.checksum import sha256_file
from smoke_video.psi_image import psi_to_condition_rgb
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_config import DatasetConfig
from smoke_video.sim.dataset_layout import CONFIG_JSON, MANIFEST, SPLITS


KINDS = ("sketch_to_psi", "masked_sketch_to_frame", "video")
OPEN_SCENES = 32  # scenes whose files a reader keeps open at once (4 handles each)
# Manifest keys a reader relies on (every manifest line has them, see dataset_build.MANIFEST_KEYS).
REQUIRED_KEYS = ("scene", "split", "prompt", "n_frames", "height", "width", "pair_frames", "psi_abs_max", "files")


class DatasetError(ValueError):
    """A dataset file is unreadable or inconsistent; the message names the file (and the scene)."""


def is_dataset(path: str | Path) -> bool:
    """True for a directory written by `build_dataset` (it has config.json and manifest.jsonl)."""
    path = Path(path)
    return (path / MANIFEST).is_file() and (path / CONFIG_JSON).is_file()


def read_config(root: str | Path) -> DatasetConfig:
    """The dataset's resolved config.json; a corrupt or foreign file is a DatasetError naming it."""
    path = Path(root) / CONFIG_JSON
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: expected a dataset config (written by build-dataset), got no file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: expected a DatasetConfig JSON object, got unreadable content ({err})") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a DatasetConfig JSON object, got {type(data).__name__}")
    try:
        return DatasetConfig.from_dict(data)
    except (TypeError, ValueError) as err:
        raise DatasetError(f"{path}: expected a valid DatasetConfig, got {err}") from None


def read_manifest(root: str | Path, split: str | None = None) -> list[dict[str, Any]]:
    """The manifest's scene entries (of `split`, or all); a truncated or corrupt line is a DatasetError naming it."""
    if split is not None and split not in SPLITS:
        raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"SmokeDataset: expected a built dataset with {MANIFEST} in {str(root)!r}")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: expected UTF-8 JSON lines, got unreadable content ({err})") from None
    entries = []
    for number, line in enumerate(lines, start=1):
        try:
            entry = json.loads(line)
        except json.JSONDecodeError as err:
            raise DatasetError(
                f"{path}: line {number}: expected one JSON object per scene, got invalid or truncated JSON ({err.msg}); "
                "rerun build-dataset on the folder to rewrite the manifest"
            ) from None
        missing = [k for k in REQUIRED_KEYS if not isinstance(entry, dict) or k not in entry]
        if missing:
            raise DatasetError(f"{path}: line {number}: expected a scene entry, got one without {missing}")
        if entry["split"] == split or split is None:
            entries.append(entry)
    return entries


def _image_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 RGB (H, W, 3) -> float32 (3, H, W) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(image)).float().div_(127.5).sub_(1.0)
    return x.permute(2, 0, 1).contiguous()  # (3, H, W)


def condition_psi_images(psi: np.ndarray) -> torch.Tensor:
    """ψ fields (..., H, W) -> their OMCM ψ images (..., 3, H, W), float32 in [-1, 1] (`psi_to_condition_rgb`, each
    field by its own max |ψ|): what a sample's `psi_image` holds."""
    rgb = torch.from_numpy(np.ascontiguousarray(psi_to_condition_rgb(psi))).float().div_(127.5).sub_(1.0)
    return rgb.movedim(-1, -3).contiguous()


def _sketch_tensor(sketch: np.ndarray) -> torch.Tensor:
    """uint8 (H, W), 255 = stroke -> float32 (1, H, W) in [0, 1], strokes 1."""
    return torch.from_numpy(np.ascontiguousarray(sketch)).float().div_(255.0).unsqueeze(0)  # (1, H, W)


# The image archives each kind of sample reads (`SmokeDataset.__getitem__`).
_KIND_ARCHIVES = {
    "sketch_to_psi": ("sketch.zip",),
    "masked_sketch_to_frame": ("masked_sketch.zip", "sketch.zip", "rgb.zip"),
    "video": ("rgb.zip", "sketch.zip"),
}


def _first_bad_frame(array: np.ndarray) -> int:
    flat = np.isfinite(array.reshape(len(array), -1)).all(axis=1)
    return int(np.argmin(flat))


def _check_archive(path: Path, entry: dict[str, Any]) -> None:
    """A scene's zip of PNG frames: readable, every member's CRC right, at least the manifest's frames."""

    try:
        with zipfile.ZipFile(path, "r") as archive:
            names = archive.namelist()
            bad = archive.testzip()
    except FileNotFoundError:
        raise DatasetError(f"{path}: expected the scene's archive (scene {entry['scene']}), got no file") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise DatasetError(
            f"{path}: expected a zip of PNG frames (scene {entry['scene']}), got an unreadable file ({err})"
        ) from None
    if bad is not None:
        stem = Path(bad).stem
        frame = f"frame {int(stem)} " if stem.isdigit() else ""
        raise DatasetError(
            f"{path}: {frame}({bad}): expected a stored PNG (scene {entry['scene']}), got a CRC mismatch"
        )
    if len(names) < entry["n_frames"]:
        raise DatasetError(f"{path}: expected {entry['n_frames']} frames (manifest), got {len(names)}")


class SmokeDataset(Dataset):
    """Samples of one kind from one split of a dataset directory written by `build_dataset`."""

    def __init__(
        self,
        root: str | Path,
        kind: str,
        split: str = "train",
        sample_frames: int | None = None,
        sample_stride: int | None = None,
        window_step: int | None = None,
        verify: bool = False,
        check: bool = True,
    ) -> None:
        """`sample_frames` / `sample_stride` default to the config's; video windows start every `window_step`
        stored frames (default: half a window span). `verify` checks every file's sha256 against the manifest;
        `check` (default) reads the files this kind of sample uses in every scene of the split once, up front
        (`check_scenes`), so that a damaged scene is named before training starts, not mid-way."""
        self.root = Path(root)
        if kind not in KINDS:
            raise ValueError(f"SmokeDataset: expected kind in {KINDS}, got {kind!r}")
        if split not in SPLITS:
            raise ValueError(f"SmokeDataset: expected split in {SPLITS}, got {split!r}")
        self.scenes = read_manifest(self.root, split)
        self.config = read_config(self.root)
        self.kind, self.split = kind, split
        if verify:
            self._verify()
        self.sample_frames = sample_frames or self.config.sample_frames
        self.sample_stride = sample_stride or self.config.sample_stride
        span = (self.sample_frames - 1) * self.sample_stride + 1
        if kind == "video" and span > self.config.clip_length:
            raise ValueError(
                f"SmokeDataset: expected a sample span (sample_frames - 1) * sample_stride + 1 <= "
                f"{self.config.clip_length} stored frames, got {span}"
            )
        step = window_step or max(1, span // 2)
        self._items: list[tuple[int, int]] = []  # (scene position, stored frame)
        for s, entry in enumerate(self.scenes):
            if kind == "sketch_to_psi":
                frames = range(entry["n_frames"])
            elif kind == "masked_sketch_to_frame":
                frames = entry["pair_frames"]
            else:
                frames = range(0, entry["n_frames"] - span + 1, step)
            self._items.extend((s, int(f)) for f in frames)
        self.psi_abs_max = max((float(e["psi_abs_max"]) for e in self.scenes), default=1.0)
        self._open: OrderedDict[int, dict[str, Any]] = OrderedDict()  # per-process LRU of open scene files
        if check:
            self.check_scenes()

    def check_scenes(self) -> None:
        """Every scene this dataset serves: its arrays finite and of the manifest's length, its archives whole
        (every member's CRC); a DatasetError naming the scene's file (and frame) otherwise."""
        used = sorted({s for s, _ in self._items})
        archives = _KIND_ARCHIVES[self.kind]
        for s in used:
            entry = self.scenes[s]
            d = self.root / "scenes" / entry["scene"]
            if self.kind != "masked_sketch_to_frame":
                for name in ("psi.npy", "psi_scale.npy"):
                    try:
                        array = sf.read_npy(d / name)
                    except ValueError as err:
                        raise DatasetError(f"scene {entry['scene']}: {err}") from None
                    if len(array) != entry["n_frames"]:
                        raise DatasetError(
                            f"{d / name}: expected {entry['n_frames']} frames (manifest), got {len(array)}"
                        )
                    if not np.issubdtype(array.dtype, np.floating) or not np.isfinite(array).all():
                        bad = "" if not np.issubdtype(array.dtype, np.floating) else _first_bad_frame(array)
                        raise DatasetError(
                            f"{d / name}: expected finite float values (scene {entry['scene']}), got "
                            + (f"NaN or Inf in frame {bad}" if bad != "" else f"dtype {array.dtype}")
                        )
            for name in archives:
                _check_archive(d / name, entry)

    def _verify(self) -> None:
        for entry in self.scenes:
            for name, record in entry["files"].items():
                path = self.root / "scenes" / entry["scene"] / name
                if not path.is_file():
                    raise DatasetError(f"SmokeDataset: {path}: expected the file the manifest lists, got none")
                if sha256_file(path) != record["sha256"]:
                    raise DatasetError(f"SmokeDataset: checksum mismatch for {path}")

    def __len__(self) -> int:
        return len(self._items)

    def locate(self, index: int) -> tuple[int, int]:
        """(scene position in `scenes`, stored frame it starts at) of sample `index`, without reading any file."""
        return self._items[index]

    def _scene(self, s: int) -> dict[str, Any]:
        """Open archives / memory maps of scene `s`, keeping at most OPEN_SCENES scenes open (file handles)."""
        if s in self._open:
            self._open.move_to_end(s)
        else:
            while len(self._open) >= OPEN_SCENES:
                _, old = self._open.popitem(last=False)
                for key in ("rgb", "sketch", "masked_sketch"):
                    old[key].close()
            d = self.root / "scenes" / self.scenes[s]["scene"]
            self._open[s] = {
                "rgb": sf.PngArchive(d / "rgb.zip", rgb=True),
                "sketch": sf.PngArchive(d / "sketch.zip", rgb=False),
                "masked_sketch": sf.PngArchive(d / "masked_sketch.zip", rgb=False),
                "psi": sf.read_npy(d / "psi.npy", mmap=True),  # (F, H, W) psi / psi_scale
                "psi_scale": sf.read_npy(d / "psi_scale.npy"),  # (F,)
            }
            n = self.scenes[s]["n_frames"]
            for name in ("psi", "psi_scale"):
                if len(self._open[s][name]) != n:
                    raise DatasetError(
                        f"{d / (name + '.npy')}: expected {n} frames (manifest), got {len(self._open[s][name])}"
                    )
        return self._open[s]

    def __getstate__(self) -> dict[str, Any]:  # DataLoader workers open their own files
        return {**self.__dict__, "_open": OrderedDict()}

    def __getitem__(self, index: int) -> dict[str, Any]:
        s, f = self._items[index]
        scene = self._scene(s)
        out: dict[str, Any] = {"prompt": self.scenes[s]["prompt"], "scene": self.scenes[s]["scene"], "frame": f}
        if self.kind == "sketch_to_psi":
            unit = np.asarray(scene["psi"][f], dtype=np.float32)  # (H, W) psi / scale, in [-1, 1]
            scale = np.float32(scene["psi_scale"][f])
            out["sketch"] = _sketch_tensor(scene["sketch"].frame(f))
            out["psi"] = torch.from_numpy(unit * scale).unsqueeze(0)  # (1, H, W)
            out["psi_image"] = condition_psi_images(unit * scale)
            out["psi_scale"] = torch.tensor(float(scale))
        elif self.kind == "masked_sketch_to_frame":
            out["masked_sketch"] = _sketch_tensor(scene["masked_sketch"].frame(f))
            out["sketch"] = _sketch_tensor(scene["sketch"].frame(f))
            out["first_frame"] = _image_tensor(scene["rgb"].frame(f))
        else:
            frames = list(range(f, f + self.sample_frames * self.sample_stride, self.sample_stride))
            psi = (
                np.asarray(scene["psi"][frames], dtype=np.float32) * scene["psi_scale"][frames, None, None]
            )  # (F, H, W)
            video = torch.stack([_image_tensor(scene["rgb"].frame(k)) for k in frames])  # (F, 3, H, W)
            out["video"] = video
            out["first_frame"] = video[0].clone()
            out["psi"] = torch.from_numpy(psi).unsqueeze(1)  # (F, 1, H, W)
            out["psi_image"] = condition_psi_images(psi)  # (F, 3, H, W)
            out["psi_scale"] = torch.from_numpy(np.abs(psi).max(axis=(1, 2)).astype(np.float32))  # (F,)
            out["sketch"] = torch.stack([_sketch_tensor(scene["sketch"].frame(k)) for k in frames])  # (F, 1, H, W)
        return out
