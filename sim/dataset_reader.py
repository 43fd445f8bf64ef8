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
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from smoke_video.psi_image import psi_to_condition_rgb
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_build import CONFIG_JSON, MANIFEST, SPLITS
from smoke_video.sim.dataset_config import DatasetConfig


KINDS = ("sketch_to_psi", "masked_sketch_to_frame", "video")
OPEN_SCENES = 32  # scenes whose files a reader keeps open at once (4 handles each)


def _image_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 RGB (H, W, 3) -> float32 (3, H, W) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(image)).float().div_(127.5).sub_(1.0)
    return x.permute(2, 0, 1).contiguous()  # (3, H, W)


def _sketch_tensor(sketch: np.ndarray) -> torch.Tensor:
    """uint8 (H, W), 255 = stroke -> float32 (1, H, W) in [0, 1], strokes 1."""
    return torch.from_numpy(np.ascontiguousarray(sketch)).float().div_(255.0).unsqueeze(0)  # (1, H, W)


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
    ) -> None:
        """`sample_frames` / `sample_stride` default to the config's; video windows start every `window_step`
        stored frames (default: half a window span). `verify` checks every file's sha256 against the manifest."""
        self.root = Path(root)
        if kind not in KINDS:
            raise ValueError(f"SmokeDataset: expected kind in {KINDS}, got {kind!r}")
        if split not in SPLITS:
            raise ValueError(f"SmokeDataset: expected split in {SPLITS}, got {split!r}")
        manifest = self.root / MANIFEST
        if not manifest.is_file():
            raise FileNotFoundError(f"SmokeDataset: expected a built dataset with {MANIFEST} in {str(self.root)!r}")
        self.config = DatasetConfig.from_dict(json.loads((self.root / CONFIG_JSON).read_text()))
        self.kind, self.split = kind, split
        self.scenes = [e for e in map(json.loads, manifest.read_text().splitlines()) if e["split"] == split]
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

    def _verify(self) -> None:
        for entry in self.scenes:
            for name, record in entry["files"].items():
                path = self.root / "scenes" / entry["scene"] / name
                if not path.is_file() or sf.sha256_file(path) != record["sha256"]:
                    raise ValueError(f"SmokeDataset: checksum mismatch for {path}")

    def __len__(self) -> int:
        return len(self._items)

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
                "psi": np.load(d / "psi.npy", mmap_mode="r"),  # (F, H, W) psi / psi_scale
                "psi_scale": np.load(d / "psi_scale.npy"),  # (F,)
            }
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
            out["psi_image"] = _image_tensor(psi_to_condition_rgb(unit * scale))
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
            out["psi_image"] = torch.stack([_image_tensor(im) for im in psi_to_condition_rgb(psi)])  # (F, 3, H, W)
            out["psi_scale"] = torch.from_numpy(np.abs(psi).max(axis=(1, 2)).astype(np.float32))  # (F,)
            out["sketch"] = torch.stack([_sketch_tensor(scene["sketch"].frame(k)) for k in frames])  # (F, 1, H, W)
        return out
