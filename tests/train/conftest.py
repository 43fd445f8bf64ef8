"""Fixtures of the training-script tests: a 32² micro dataset built once per session with the project's builder."""

import shutil
from pathlib import Path

import pytest

from smoke_video.sim.dataset_build import build_dataset
from smoke_video.sim.dataset_config import DatasetConfig, preset_config
from smoke_video.train.validation import TRAIN_LOG, read_jsonl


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


def _check_resume(module, argv: list, out: Path) -> list[dict]:
    """After a finished run of `module` in `out`: delete its last checkpoint and final/, resume from the checkpoint
    before, and check that the train log has every step again with the same losses; returns the resumed log."""
    full = read_jsonl(out / TRAIN_LOG)
    last = max(out.glob("checkpoint-*"), key=lambda path: int(path.name.split("-")[1]))
    shutil.rmtree(last)
    shutil.rmtree(out / "final")
    _run_script(module, [*argv, "--resume_from_checkpoint", "latest"])
    resumed = read_jsonl(out / TRAIN_LOG)
    assert [r["step"] for r in resumed] == [r["step"] for r in full] == list(range(1, len(full) + 1))
    for a, b in zip(full, resumed):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-5), a["step"]
    return resumed


@pytest.fixture(scope="session")
def check_resume():
    """`check_resume(module, argv, out)`: the interrupted run (its last checkpoint and final/ deleted) resumes to
    the uninterrupted run's losses, step for step."""
    return _check_resume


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
