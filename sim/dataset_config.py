"""Dataset configuration: a frozen dataclass, two presets, validation naming the field (Dissertation Sec. 7.1, 7.2).

Paper scale (Sec. 7.2): 580 videos x 320 frames at 384 x 384, clip frames 80-240 kept for
training, 17-frame training samples at 8 fps, 20 random sketch / first-frame pairs per video.
The resolved config is saved as `config.json` beside the data it produced.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from smoke_video.sim.params import FAMILIES


class ConfigError(ValueError):
    """A bad config value; `field` names the DatasetConfig field (the CLI maps it to `--field-name`)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that determines the dataset's content (worker count and sharding do not)."""

    preset: str = "tiny"  # name of the preset this config started from (informational)
    height: int = 64  # grid cells = image pixels in y
    width: int = 64  # grid cells = image pixels in x
    n_scenes: int = 24  # number of simulated videos
    n_frames: int = 100  # frames per video (the paper's length; frames >= clip_end are skipped: none is stored)
    clip_start: int = 40  # first stored frame (inclusive; earlier frames are simulated, not stored)
    clip_end: int = 80  # stored frames are [clip_start, clip_end)
    steps_per_frame: int = 1  # solver steps per output frame
    dt: float = 0.0  # time step for every scene (> 0); 0 = keep the scene generator's dt
    family: str = "random"  # forcing family: "random" (drawn per scene) or one of smoke_video.sim.params.FAMILIES
    physics: str = "learnable"  # scene style (smoke_video.sim.scene.PHYSICS): "learnable" or "paper-literal" (Sec. 7.1.1 as written)
    video_fps: int = 8  # frame rate of the stored clip (frames per second of the video)
    sample_frames: int = 17  # frames per video training sample
    sample_fps: int = 8  # frame rate of a training sample; stride = video_fps / sample_fps stored frames
    pairs_per_scene: int = 8  # sketch / first-frame pairs drawn (without replacement) from each clip
    sketch_k: int = 200  # streamline seeds at the k fastest cells (Alg. 4.2, Sec. 7.1.2)
    sketch_step: float = 1.0 / 96  # streamline RK4 step as a fraction of the shorter side (4 px at 384)
    sketch_separation: float = 1.0 / 32  # min gap between strokes, fraction of the shorter side (0 = Alg. 4.2 as is)
    mask_threshold: float = 0.1  # masked sketch keeps strokes where the render's smoke opacity exceeds this
    mask_dilation: float = 0.02  # ... after dilating that mask by this fraction of the shorter image side
    psi_dtype: str = "float32"  # storage dtype of psi / psi_scale ("float32": exact velocity, "float16": ~1e-3)
    png_level: int = 1  # PNG (zlib) compression level 0-9 of stored images (1: fastest, ~3 % larger than 3)
    val_fraction: float = 0.1  # fraction of scenes in the validation split
    test_fraction: float = 0.1  # fraction of scenes in the test split
    seed: int = 0  # root seed; scene i's seed is derived from (seed, i)

    def __post_init__(self) -> None:
        ints = {"height": 8, "width": 8, "n_scenes": 1, "n_frames": 1, "clip_start": 0, "clip_end": 1}
        ints |= {"steps_per_frame": 1, "video_fps": 1, "sample_frames": 1, "sample_fps": 1, "pairs_per_scene": 0}
        ints |= {"sketch_k": 1, "png_level": 0, "seed": 0}
        for name, low in ints.items():
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ConfigError(name, f"expected an integer >= {low}, got {value!r}")
        floats = ("dt", "sketch_step", "sketch_separation", "mask_threshold", "mask_dilation")
        for name in (*floats, "val_fraction", "test_fraction"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(name, f"expected a finite number >= 0, got {value!r}")
        if not self.sketch_step > 0:
            raise ConfigError("sketch_step", f"expected a number > 0, got {self.sketch_step!r}")
        if self.png_level > 9:
            raise ConfigError("png_level", f"expected 0..9, got {self.png_level}")
        if self.family != "random" and self.family not in FAMILIES:
            raise ConfigError("family", f"expected 'random' or one of {FAMILIES}, got {self.family!r}")
        if self.physics not in ("learnable", "paper-literal"):
            raise ConfigError("physics", f"expected 'learnable' or 'paper-literal', got {self.physics!r}")
        if self.psi_dtype not in ("float16", "float32"):
            raise ConfigError("psi_dtype", f"expected 'float16' or 'float32', got {self.psi_dtype!r}")
        if not self.clip_start < self.clip_end <= self.n_frames:
            raise ConfigError(
                "clip_end",
                f"expected clip_start < clip_end <= n_frames, got {self.clip_start}, {self.clip_end}, {self.n_frames}",
            )
        if self.video_fps % self.sample_fps:
            raise ConfigError("sample_fps", f"expected a divisor of video_fps={self.video_fps}, got {self.sample_fps}")
        if self.sample_span > self.clip_length:
            raise ConfigError(
                "sample_frames",
                f"expected a sample span (sample_frames - 1) * stride + 1 = {self.sample_span} <= clip length {self.clip_length}",
            )
        if self.pairs_per_scene > self.clip_length:
            raise ConfigError(
                "pairs_per_scene", f"expected <= clip length {self.clip_length}, got {self.pairs_per_scene}"
            )
        if self.val_fraction + self.test_fraction >= 1.0:
            raise ConfigError(
                "val_fraction",
                f"expected val_fraction + test_fraction < 1, got {self.val_fraction} + {self.test_fraction}",
            )

    @property
    def clip_length(self) -> int:
        """Stored frames per scene."""
        return self.clip_end - self.clip_start

    @property
    def sample_stride(self) -> int:
        """Stored frames between two frames of a training sample."""
        return self.video_fps // self.sample_fps

    @property
    def sample_span(self) -> int:
        """Stored frames covered by one training sample."""
        return (self.sample_frames - 1) * self.sample_stride + 1

    def replace(self, **changes: Any) -> DatasetConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DatasetConfig:
        """Inverse of `to_dict`; unknown keys are an error."""
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(unknown[0], f"unknown DatasetConfig field(s) {unknown}")
        return cls(**d)


# The presets: `tiny` builds in minutes on 2 cores (tests); `cpu` is the data of the CPU training recipe
# (train/recipes/cpu.yaml: 200 scenes at 64², 96 stored frames, 16-frame samples every 4th frame so that a
# sample shows motion); `paper` is Sec. 7.2's dataset.
PRESETS: dict[str, DatasetConfig] = {
    "tiny": DatasetConfig(),
    "cpu": DatasetConfig(
        preset="cpu",
        n_scenes=200,
        n_frames=136,
        clip_start=40,
        clip_end=136,
        video_fps=24,
        sample_fps=6,
        sample_frames=16,
        pairs_per_scene=16,
    ),
    "paper": DatasetConfig(
        preset="paper",
        height=384,
        width=384,
        n_scenes=580,
        n_frames=320,
        clip_start=80,
        clip_end=240,
        video_fps=24,
        sample_fps=8,
        pairs_per_scene=20,
        psi_dtype="float16",  # half the disk (29 GiB); velocity from psi then has ~1e-3 relative error
    ),
}


def preset_config(name: str, **overrides: Any) -> DatasetConfig:
    """The named preset with some fields overridden (validated)."""
    if name not in PRESETS:
        raise ConfigError("preset", f"expected one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name].replace(**overrides)
