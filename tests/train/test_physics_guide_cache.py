"""The video scripts' physics guide: cached per clip, encoded like the pipeline's, dropped per clip on request."""

import numpy as np
import pytest
import torch

from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.video_guide import PhysicsGuideSettings, physics_guide_frames
from smoke_video.train.objectives import sample_timesteps
from smoke_video.train.physics_guide_cache import PhysicsGuideCache


def test_the_cache_serves_the_simulated_guide_and_reads_it_back(micro_dataset, tmp_path):
    clips = SmokeDataset(micro_dataset, "video", "train", sample_frames=4)
    settings = PhysicsGuideSettings(buoyancy=0.03)
    cache = PhysicsGuideCache(clips, settings, tmp_path, 4)
    sample = cache[0]
    first = ((sample["first_frame"] + 1) / 2).clamp(0, 1).permute(1, 2, 0).numpy()
    expected = physics_guide_frames(first, sample["psi"][0, 0].numpy(), 4, settings)
    guide = ((sample["guide"] + 1) / 2).permute(0, 2, 3, 1).numpy()
    assert sample["guide"].shape == (4, 3, *sample["first_frame"].shape[-2:])
    assert np.abs(guide - expected).max() <= 0.5 / 255 + 1e-6  # stored as uint8
    (path,) = cache.folder.glob("*.npy")
    stamp = path.stat().st_mtime_ns
    again = PhysicsGuideCache(clips, settings, tmp_path, 4)[0]
    assert torch.equal(again["guide"], sample["guide"]) and path.stat().st_mtime_ns == stamp
    other = PhysicsGuideCache(clips, PhysicsGuideSettings(buoyancy=0.0), tmp_path, 4)
    assert other.folder != cache.folder  # other settings: another folder
    path.write_bytes(b"damaged")
    assert torch.equal(PhysicsGuideCache(clips, settings, tmp_path, 4)[0]["guide"], sample["guide"])


def test_timesteps_can_be_drawn_below_a_bound():
    class Scheduler:
        config = type("C", (), {"num_train_timesteps": 1000})()

    t = sample_timesteps(4096, Scheduler(), torch.Generator().manual_seed(0), high=300)
    assert int(t.max()) < 300 and int(t.min()) >= 0 and int(t.max()) > 250
    t = sample_timesteps(4096, Scheduler(), torch.Generator().manual_seed(0), low=900)
    assert int(t.min()) == 900 and int(t.max()) == 999  # t = T - 1 included: the one-step mean's timestep
    with pytest.raises(ValueError, match="timesteps: expected 0 <= low < high = 300, got low = 300"):
        sample_timesteps(4, Scheduler(), high=300, low=300)
