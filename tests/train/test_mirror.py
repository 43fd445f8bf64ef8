"""Mirror augmentation of video clips (`train/mirror.py`): the mirrored clip is the same physics seen in a mirror."""

import numpy as np
import pytest
import torch

from smoke_video.psi_image import image_velocity_from_psi, psi_to_condition_rgb
from smoke_video.sim.video_guide import PhysicsGuideSettings, physics_guide_frames
from smoke_video.train.mirror import mirror_clips, mirror_prompt, mirror_psi
from smoke_video.train.video_setup import random_rows


H = W = 24


def _psi(seed: int = 0) -> torch.Tensor:
    """A smooth stream function that is 0 on the walls, as our scenes' are."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:H, 0:W] / (H - 1.0)
    psi = np.sin(np.pi * rows) * np.sin(np.pi * cols) * (1.0 + rng.normal(0, 0.3, (H, W)))
    psi[0], psi[:, 0] = 0.0, 0.0
    return torch.from_numpy(psi.astype(np.float32))


def test_the_mirrored_psi_is_the_mirrored_flow():
    psi = _psi()
    u, v = image_velocity_from_psi(psi.numpy())
    mu, mv = image_velocity_from_psi(mirror_psi(psi).numpy())
    assert np.abs(mu + u[:, ::-1]).max() < 1e-6  # rightward becomes leftward at the mirrored point
    assert np.abs(mv - v[:, ::-1]).max() < 1e-6  # upward stays upward
    assert torch.equal(mirror_psi(mirror_psi(psi)), psi)


@pytest.mark.parametrize(
    "prompt, mirrored",
    [
        (
            "thick white smoke drifting up and left, black background",
            "thick white smoke drifting up and right, black background",
        ),
        (
            "soft red smoke drifting rightward, light blue background",
            "soft red smoke drifting leftward, light blue background",
        ),
        ("bright smoke swirling, dark grey background", "bright smoke swirling, dark grey background"),
    ],
)
def test_a_prompt_swaps_left_and_right(prompt, mirrored):
    assert mirror_prompt(prompt) == mirrored and mirror_prompt(mirrored) == prompt


def test_the_physics_guide_of_a_mirrored_clip_is_the_mirrored_guide():
    """The guide has no handedness, so a mirrored clip and its mirrored cached guide are a consistent pair."""
    rows, cols = np.mgrid[0:H, 0:W]
    alpha = np.exp(-((rows - 15.0) ** 2 + (cols - 8.0) ** 2) / 10.0)[..., None]
    frame = (0.1 + 0.8 * alpha * np.array([1.0, 0.5, 0.2])).astype(np.float32)
    settings = PhysicsGuideSettings(guidance=0.5, buoyancy=0.05)
    psi = 3.0 * _psi(1)
    guide = physics_guide_frames(frame, psi.numpy(), 4, settings)
    mirrored = physics_guide_frames(frame[:, ::-1].copy(), mirror_psi(psi).numpy(), 4, settings)
    assert np.abs(guide[1:] - guide[:1]).max() > 0.05  # it moved
    assert np.abs(mirrored - guide[:, :, ::-1]).max() < 1e-4


def _batch() -> dict:
    torch.manual_seed(0)
    clips = [torch.stack([_psi(i + 2 * b) for i in range(3)]) for b in range(2)]
    psi = torch.stack(clips)[:, :, None]  # (2, 3, 1, H, W)
    image = torch.from_numpy(psi_to_condition_rgb(psi[:, :, 0].numpy())).float().div(127.5).sub(1.0)
    video = torch.rand(2, 3, 3, H, W) * 2 - 1
    return {
        "video": video,
        "first_frame": video[:, 0].clone(),
        "guide": torch.rand(2, 3, 3, H, W),
        "psi": psi,
        "psi_image": image.movedim(-1, -3),
        "psi_scale": psi.abs().amax(dim=(2, 3, 4)),
        "sketch": torch.rand(2, 3, 1, H, W),
        "prompt": ["smoke drifting leftward", "smoke drifting upward"],
        "scene": ["a", "b"],
    }


def test_only_the_chosen_clips_are_mirrored_and_twice_is_the_clip():
    batch = _batch()
    out = mirror_clips(batch, torch.tensor([True, False]))
    for key in ("video", "first_frame", "guide", "sketch"):
        assert torch.equal(out[key][0], batch[key][0].flip(-1)) and torch.equal(out[key][1], batch[key][1]), key
    assert torch.equal(out["psi"][0], mirror_psi(batch["psi"][0])) and torch.equal(out["psi"][1], batch["psi"][1])
    expected = psi_to_condition_rgb(out["psi"][0, :, 0].numpy())
    assert np.array_equal(np.round((out["psi_image"][0].movedim(-3, -1).numpy() + 1) * 127.5), expected)
    assert out["prompt"] == ["smoke drifting rightward", "smoke drifting upward"]
    assert torch.equal(out["psi_scale"], batch["psi_scale"])
    back = mirror_clips(out, torch.tensor([True, False]))
    for key in ("video", "guide", "psi", "sketch"):
        assert torch.equal(back[key], batch[key]), key
    assert torch.allclose(back["psi_image"], batch["psi_image"]) and back["prompt"] == batch["prompt"]
    assert torch.equal(batch["video"], _batch()["video"])  # the reader's batch itself is not changed


def test_mirrored_rows_draw_from_the_global_rng_and_are_refused_for_another_batch():
    assert random_rows(4, 0.0) is None
    torch.manual_seed(3)
    first = random_rows(64, 0.5)
    torch.manual_seed(3)
    assert torch.equal(first, random_rows(64, 0.5)) and 10 < int(first.sum()) < 54
    with pytest.raises(ValueError, match=r"mirror_clips: expected rows \(B,\) for a batch of 2, got \(3,\)"):
        mirror_clips(_batch(), torch.tensor([True, False, True]))
