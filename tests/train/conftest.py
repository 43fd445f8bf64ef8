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


def _run_script(module, argv: list) -> None:
    """Run a training script in-process, as `python -m smoke_video.train.<script> ARGV` would."""
    module.main(module.parse_args([str(a) for a in argv]))


# Small settings of every test run: 2 optimizer steps, tiny batches, few validation samples and steps.
QUICK = ["--max_train_steps", 2, "--train_batch_size", 4, "--checkpointing_steps", 2, "--validation_steps", 2]


@pytest.fixture(scope="session")
def run_script():
    """`run_script(module, argv)`: a training script's `main(parse_args(argv))` in this process."""
    return _run_script


@pytest.fixture(scope="session")
def quick():
    """Arguments for a 2-step run: `--max_train_steps 2 --train_batch_size 4`, checkpoint and validate at 2."""
    return list(QUICK)


@pytest.fixture(scope="session")
def trained_autoencoders(micro_dataset, tmp_path_factory) -> dict[str, Path]:
    """final/ folders of train_autoencoder.py for every target, after 2 steps on the micro dataset."""
    from smoke_video.train import train_autoencoder

    finals = {}
    for target in ("psi", "sketch", "masked_sketch", "frame", "video_frame"):
        out = tmp_path_factory.mktemp(f"ae_{target}")
        argv = ["--target", target, "--data", micro_dataset, "--output_dir", out, *QUICK]
        _run_script(train_autoencoder, argv + ["--num_validation_samples", 4, "--latent_stat_samples", 16])
        finals[target] = out / "final"
    return finals


@pytest.fixture(scope="session")
def image_unet_final(micro_dataset, trained_autoencoders, tmp_path_factory) -> Path:
    """final/ of train_image_unet.py (an SD1.5-layout folder) after 2 steps on the micro dataset."""
    from smoke_video.train import train_image_unet

    out = tmp_path_factory.mktemp("image_unet")
    argv = ["--vae", trained_autoencoders["video_frame"], "--data", micro_dataset, "--output_dir", out, *QUICK]
    _run_script(
        train_image_unet,
        argv + ["--num_validation_samples", 4, "--num_validation_images", 1, "--validation_inference_steps", 2],
    )
    return out / "final"
