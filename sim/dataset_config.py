"""Dataset configuration: frozen dataclasses, two presets, validation naming the field (Dissertation Sec. 7.1, 7.2).

`SceneConfig` is how one scene is simulated and derived (`smoke-video simulate` builds one); `DatasetConfig`
adds the dataset's extent, clips, samples, storage and splits. Field help lives in `field(metadata={"help": ...})`
and both command lines generate their options from it; None means unset.

Paper scale (Sec. 7.2): 580 videos x 320 frames at 384 x 384, clip frames 80-240 kept for
training, 17-frame training samples at 8 fps, 20 random sketch / first-frame pairs per video.
The resolved config is saved as `config.json` beside the data it produced.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

from smoke_video.sim.params import FAMILIES
from smoke_video.sim.scene import PHYSICS


class ConfigError(ValueError):
    """A bad config value; `field` names the DatasetConfig field (the CLI maps it to `--field-name`)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


_Config = TypeVar("_Config", bound="SceneConfig")

# Upper bounds: beyond them a run cannot fit in memory or cannot be right (refused with the reason).
MAX_SIDE = 8192  # grid cells per side: one float32 field of 8192^2 is 256 MiB, a scene needs dozens
MAX_STEPS_PER_FRAME = 1000  # solver steps per frame; the CFL substeps already split fast steps
MAX_DT = 8.0  # time step, in default steps: at most max_substeps (8) CFL substeps keep advection stable
MAX_SKETCH_K = 1_000_000  # streamline seeds
MAX_COUNT = 10_000_000  # scenes, frames, pairs, fps: any count beyond this is a typo, not a dataset
MAX_SEED = 2**63 - 1  # NumPy SeedSequence takes any int; the scene seeds it derives are 63-bit


def _help(text: str, **more: Any) -> dict[str, Any]:
    return {"help": text, **more}


@dataclass(frozen=True)
class SceneConfig:
    """How one scene is simulated and its frames derived; `smoke-video simulate` and `build-dataset` share it.

    Each field's help (`metadata["help"]`) is its documentation and the command lines' option help. None means
    unset: the scene generator's value is kept.
    """

    height: int = field(default=64, metadata=_help("grid cells = image pixels in y"))
    width: int = field(default=64, metadata=_help("grid cells = image pixels in x"))
    steps_per_frame: int = field(default=1, metadata=_help("solver steps per output frame"))
    dt: float | None = field(
        default=None, metadata=_help("time step of every scene (> 0); unset: the scene generator's")
    )
    family: str | None = field(
        default=None,
        metadata=_help(f"forcing family, one of {FAMILIES}; unset: drawn per scene", cli_unset="random"),
    )
    physics: str = field(
        default="learnable",
        metadata=_help(f"scene style, one of {PHYSICS} (paper-literal: Sec. 7.1.1 as written; see sim/scene.py)"),
    )
    sketch_k: int = field(
        default=200, metadata=_help("streamline seeds at the k fastest cells (Alg. 4.2, Sec. 7.1.2)")
    )
    sketch_step: float = field(
        default=1.0 / 96, metadata=_help("streamline RK4 step as a fraction of the shorter side (4 px at 384)")
    )
    sketch_separation: float = field(
        default=1.0 / 32, metadata=_help("min gap between strokes, fraction of the shorter side (0 = Alg. 4.2 as is)")
    )
    mask_threshold: float = field(
        default=0.1, metadata=_help("masked sketch keeps strokes where the render's smoke opacity exceeds this")
    )
    mask_dilation: float = field(
        default=0.02, metadata=_help("... after dilating that mask by this fraction of the shorter image side")
    )

    def __post_init__(self) -> None:
        _check_ints(self, {"height": 8, "width": 8, "steps_per_frame": 1, "sketch_k": 1})
        for name, high, why in (
            ("height", MAX_SIDE, "a larger grid's fields do not fit in memory"),
            ("width", MAX_SIDE, "a larger grid's fields do not fit in memory"),
            ("steps_per_frame", MAX_STEPS_PER_FRAME, "CFL substeps already split fast steps"),
            ("sketch_k", MAX_SKETCH_K, "streamline seeds"),
        ):
            if getattr(self, name) > high:
                raise ConfigError(name, f"expected an integer <= {high:,} ({why}), got {getattr(self, name):,}")
        _check_floats(self, ("sketch_step", "sketch_separation", "mask_threshold", "mask_dilation"))
        if self.dt is not None:
            _check_floats(self, ("dt",))
            if not 0 < self.dt <= MAX_DT:
                raise ConfigError(
                    "dt",
                    f"expected a time step in (0, {MAX_DT:g}] (default steps; larger ones outrun the CFL substeps), "
                    f"got {self.dt!r}",
                )
        if not self.sketch_step > 0:
            raise ConfigError("sketch_step", f"expected a number > 0, got {self.sketch_step!r}")
        if self.family is not None and self.family not in FAMILIES:
            raise ConfigError("family", f"expected one of {FAMILIES} (or None: drawn per scene), got {self.family!r}")
        if self.physics not in PHYSICS:
            raise ConfigError("physics", f"expected one of {PHYSICS}, got {self.physics!r}")

    def replace(self: _Config, **changes: Any) -> _Config:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls: type[_Config], d: dict[str, Any]) -> _Config:
        """Inverse of `to_dict`; unknown keys are an error. Files written before None meant unset (dt 0.0, family
        "random") read as None."""
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ConfigError(unknown[0], f"unknown {cls.__name__} field(s) {unknown}")
        d = dict(d)
        if d.get("dt") == 0.0:
            d["dt"] = None
        if d.get("family") == "random":
            d["family"] = None
        return cls(**d)


def _check_ints(cfg: object, lows: dict[str, int]) -> None:
    for name, low in lows.items():
        value = getattr(cfg, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ConfigError(name, f"expected an integer >= {low}, got {value!r}")


def _check_floats(cfg: object, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value < 0:
            raise ConfigError(name, f"expected a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class DatasetConfig(SceneConfig):
    """Everything that determines the dataset's content (worker count and sharding do not): its scenes' settings
    (`SceneConfig`) and its extent, clips, training samples, storage and splits."""

    preset: str = field(default="tiny", metadata=_help("name of the preset this config started from (informational)"))
    n_scenes: int = field(default=24, metadata=_help("number of simulated videos"))
    n_frames: int = field(
        default=100,
        metadata=_help("frames per video (the paper's length; frames >= clip_end are skipped: none is stored)"),
    )
    clip_start: int = field(
        default=40, metadata=_help("first stored frame (inclusive; earlier frames are simulated, not stored)")
    )
    clip_end: int = field(default=80, metadata=_help("stored frames are [clip_start, clip_end)"))
    video_fps: int = field(default=8, metadata=_help("frame rate of the stored clip (frames per second of the video)"))
    sample_frames: int = field(default=17, metadata=_help("frames per video training sample"))
    sample_fps: int = field(
        default=8, metadata=_help("frame rate of a training sample; stride = video_fps / sample_fps stored frames")
    )
    pairs_per_scene: int = field(
        default=8, metadata=_help("sketch / first-frame pairs drawn (without replacement) from each clip")
    )
    psi_dtype: str = field(
        default="float32",
        metadata=_help('storage dtype of psi / psi_scale ("float32": exact velocity, "float16": ~1e-3)'),
    )
    png_level: int = field(
        default=1,
        metadata=_help("PNG (zlib) compression level 0-9 of stored images (1: fastest, ~3 % larger than 3)"),
    )
    val_fraction: float = field(default=0.1, metadata=_help("fraction of scenes in the validation split"))
    test_fraction: float = field(default=0.1, metadata=_help("fraction of scenes in the test split"))
    seed: int = field(default=0, metadata=_help("root seed; scene i's seed is derived from (seed, i)"))

    def __post_init__(self) -> None:
        super().__post_init__()
        ints = {"n_scenes": 1, "n_frames": 1, "clip_start": 0, "clip_end": 1, "video_fps": 1, "sample_frames": 1}
        ints |= {"sample_fps": 1, "pairs_per_scene": 0, "png_level": 0, "seed": 0}
        _check_ints(self, ints)
        for name in ("n_scenes", "n_frames", "clip_start", "clip_end", "video_fps", "sample_frames", "sample_fps"):
            if getattr(self, name) > MAX_COUNT:
                raise ConfigError(name, f"expected an integer <= {MAX_COUNT:,}, got {getattr(self, name):,}")
        if self.seed > MAX_SEED:
            raise ConfigError("seed", f"expected an integer in [0, 2**63 - 1], got {self.seed}")
        _check_floats(self, ("val_fraction", "test_fraction"))
        if self.png_level > 9:
            raise ConfigError("png_level", f"expected 0..9, got {self.png_level}")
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
    def scene(self) -> SceneConfig:
        """This dataset's per-scene settings."""
        return SceneConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(SceneConfig)})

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
