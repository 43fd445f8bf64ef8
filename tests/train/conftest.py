"""Fixtures of the training-script tests: a 32² micro dataset built once per session with the project's builder."""

from pathlib import Path

import pytest

from smoke_video.sim.dataset_build import build_dataset
from smoke_video.sim.dataset_config import DatasetConfig, preset_config


# 6 scenes (4 train / 1 val / 1 test), 12 stored frames each at 32²; video samples: 4 frames, stride 2.
# Train split: 48 sketch -> ψ samples, 16 masked-sketch / first-frame pairs, 8 video windows. Builds in < 1 s
# once numba's kernels are cached (the first build on a machine compiles them: ~20 s).
MICRO_DATASET = preset_config(
    "tiny",
    height=32,
    width=32,
    n_scenes=6,
    n_frames=16,
    clip_start=4,
    clip_end=16,
    video_fps=8,
    sample_fps=4,
    sample_frames=4,
    pairs_per_scene=4,
    val_fraction=0.17,
    test_fraction=0.17,
    seed=1,
)


@pytest.fixture(scope="session")
def micro_dataset_config() -> DatasetConfig:
    return MICRO_DATASET


@pytest.fixture(scope="session")
def micro_dataset(tmp_path_factory) -> Path:
    """Root of a built micro dataset (read it with `SmokeDataset(root, kind, split)`); do not write into it."""
    root = tmp_path_factory.mktemp("micro_dataset")
    build_dataset(MICRO_DATASET, root, progress=False)
    return root
