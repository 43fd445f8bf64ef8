"""train_autoencoder.py --style_copies: every frame once more through each procedural style (the style base's decoder)."""

import json

import numpy as np
import pytest
import torch

from smoke_video.image_range import unit_rgb
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.procedural_style import get_style
from smoke_video.train import train_autoencoder
from smoke_video.train.train_autoencoder import AutoencoderInputs


def test_style_copies_follow_the_frames_through_each_style(micro_dataset):
    plain = AutoencoderInputs(micro_dataset, "frame", "train")
    styled = AutoencoderInputs(micro_dataset, "frame", "train", style_copies=("inkwash", "pencil"))
    n = len(plain)
    assert len(styled) == 3 * n
    for i in (0, n - 1):
        frame = plain[i]
        assert torch.equal(styled[i], frame)
        for k, name in enumerate(("inkwash", "pencil"), start=1):
            expected = get_style(name)(unit_rgb(frame).permute(1, 2, 0).numpy())
            got = styled[k * n + i]
            assert got.shape == frame.shape and got.min() >= -1.0 and got.max() <= 1.0
            np.testing.assert_allclose(unit_rgb(got).permute(1, 2, 0).numpy(), expected, atol=1e-6)
    with pytest.raises(IndexError, match="out of range"):
        styled[3 * n]
    with pytest.raises(ValueError, match="style copies need a frame target"):
        AutoencoderInputs(micro_dataset, "sketch", "train", style_copies=("inkwash",))


def test_train_autoencoder_trains_on_the_style_copies_and_refuses_bad_ones(micro_dataset, tmp_path, run_script, quick):
    base = ["--data", micro_dataset, "--output_dir", tmp_path, *quick, "--num_validation_samples", 4]
    base += ["--latent_stat_samples", 16, "--target", "frame"]
    frames = len(SmokeDataset(micro_dataset, "video", "train", sample_frames=1, sample_stride=1, window_step=1))
    run_script(train_autoencoder, [*base, "--train_batch_size", frames + 1, "--style_copies", "pencil"])  # 2x
    assert json.loads((tmp_path / "final" / "training.json").read_text())["args"]["style_copies"] == ["pencil"]
    with pytest.raises(ValueError, match="--style_copies: expected --target frame or video_frame"):
        run_script(train_autoencoder, [*base[:-1], "psi", "--style_copies", "pencil"])
    with pytest.raises(ValueError, match=r"procedural style: expected one of \['inkwash', 'pencil'\]"):
        run_script(train_autoencoder, [*base, "--style_copies", "watercolour"])
