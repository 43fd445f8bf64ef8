"""`torch.utils.data.Dataset` over a built dataset, serving the three sample kinds of Dissertation Sec. 7.1.

Kinds (every image tensor is float32 in [-1, 1], channels first, row 0 = top; H x W pixels):

- "sketch_to_psi" — one sample per stored frame (stream function generator, Fig. 7.6):
  `sketch` (1, H, W): +1 = stroke, -1 = background; `psi` (1, H, W): psi / psi_scale in [-1, 1];
  `psi_image` (3, H, W): the rainbow colormap of psi (red = +, blue = -, `psi_to_rgb`);
  `psi_scale` () float32: max |psi| of the frame (psi = psi * psi_scale, in cells x velocity).
- "masked_sketch_to_frame" — one sample per sketch / first-frame pair (`pairs_per_scene` per
  scene, Sec. 7.1.2): `masked_sketch` (1, H, W), `sketch` (1, H, W), `first_frame` (3, H, W) the RGB render.
- "video" — `sample_frames` frames at `sample_stride` (video AnimateDiff + OMCM, eq. 7.1):
  `video` (F, 3, H, W); `first_frame` (3, H, W) = video[0]; `psi` (F, 1, H, W) divided by the
  clip's max |psi| so that one colour means one value across the clip; `psi_image` (F, 3, H, W)
  colormapped with that shared scale; `psi_scale` () float32 that scale.

Every sample also has `prompt` (str), `scene` (str) and `frame` (int, stored clip frame of the
sample's first frame). The default collate turns strings into lists and ints into tensors.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from smoke_video.psi_image import psi_to_rgb
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_build import CONFIG_JSON, MANIFEST, SPLITS
from smoke_video.sim.dataset_config import DatasetConfig


KINDS = ("sketch_to_psi", "masked_sketch_to_frame", "video")


def _image_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 (H, W) or (H, W, 3) -> float32 (C, H, W) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(image)).float().div_(127.5).sub_(1.0)
    return x.unsqueeze(0) if x.ndim == 2 else x.permute(2, 0, 1).contiguous()  # (C, H, W)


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
        self._open: dict[int, dict[str, Any]] = {}  # per-process cache of open archives / memory maps

    def _verify(self) -> None:
        for entry in self.scenes:
            for name, record in entry["files"].items():
                path = self.root / "scenes" / entry["scene"] / name
                if not path.is_file() or sf.sha256_file(path) != record["sha256"]:
                    raise ValueError(f"SmokeDataset: checksum mismatch for {path}")

    def __len__(self) -> int:
        return len(self._items)

    def _scene(self, s: int) -> dict[str, Any]:
        if s not in self._open:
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
        return {**self.__dict__, "_open": {}}

    def __getitem__(self, index: int) -> dict[str, Any]:
        s, f = self._items[index]
        scene = self._scene(s)
        out: dict[str, Any] = {"prompt": self.scenes[s]["prompt"], "scene": self.scenes[s]["scene"], "frame": f}
        if self.kind == "sketch_to_psi":
            psi = np.asarray(scene["psi"][f], dtype=np.float32)  # (H, W) in [-1, 1]
            out["sketch"] = _image_tensor(scene["sketch"].frame(f))
            out["psi"] = torch.from_numpy(psi).unsqueeze(0)  # (1, H, W)
            out["psi_image"] = _image_tensor(psi_to_rgb(psi, vmax=1.0))
            out["psi_scale"] = torch.tensor(float(scene["psi_scale"][f]))
        elif self.kind == "masked_sketch_to_frame":
            out["masked_sketch"] = _image_tensor(scene["masked_sketch"].frame(f))
            out["sketch"] = _image_tensor(scene["sketch"].frame(f))
            out["first_frame"] = _image_tensor(scene["rgb"].frame(f))
        else:
            frames = list(range(f, f + self.sample_frames * self.sample_stride, self.sample_stride))
            psi = np.asarray(scene["psi"][frames], dtype=np.float32) * scene["psi_scale"][frames, None, None]
            vmax = float(np.max(np.abs(psi))) or 1.0
            psi /= vmax  # (F, H, W) in [-1, 1], one scale for the clip
            video = torch.stack([_image_tensor(scene["rgb"].frame(k)) for k in frames])  # (F, 3, H, W)
            out["video"] = video
            out["first_frame"] = video[0].clone()
            out["psi"] = torch.from_numpy(psi).unsqueeze(1)  # (F, 1, H, W)
            out["psi_image"] = torch.stack([_image_tensor(im) for im in psi_to_rgb(psi, vmax=1.0)])  # (F, 3, H, W)
            out["psi_scale"] = torch.tensor(vmax, dtype=torch.float32)
        return out
