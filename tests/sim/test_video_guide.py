"""The physics guide: the first frame's smoke simulated under ψ guidance and buoyancy (`sim.video_guide`)."""

import numpy as np
import pytest

from smoke_video.sim.render import RenderParams, background_image, composite
from smoke_video.sim.video_guide import PhysicsGuideSettings, estimate_background, physics_guide_frames


H = W = 32


def _frame(background: str = "dark blue to black", colour: str = "white") -> np.ndarray:
    look = RenderParams(smoke_colour=colour, background=background, gain=3.0)
    rows, cols = np.mgrid[0:H, 0:W]
    alpha = np.exp(-((rows - 16.0) ** 2 + (cols - 10.0) ** 2) / 12.0).astype(np.float32)
    return composite(alpha, look, background_image(look, H, W)).astype(np.float32) / 255.0


def _smoke_centre(frame: np.ndarray, background: np.ndarray) -> tuple[float, float]:
    weight = np.linalg.norm(frame - background, axis=-1)
    rows, cols = np.mgrid[0:H, 0:W]
    return float((weight * rows).sum() / weight.sum()), float((weight * cols).sum() / weight.sum())


@pytest.mark.parametrize("background", ["black", "light blue", "dark blue to black"])
def test_the_background_of_a_render_is_recovered(background):
    frame = _frame(background)
    look = RenderParams(smoke_colour="white", background=background, gain=3.0)
    assert np.abs(estimate_background(frame) - background_image(look, H, W)).max() < 0.02


def test_a_zero_psi_without_buoyancy_or_decay_repeats_the_first_frame():
    frame = _frame()
    settings = PhysicsGuideSettings(buoyancy=0.0, decay=0.0)
    video = physics_guide_frames(frame, np.zeros((H, W), np.float32), 5, settings)
    assert video.shape == (5, H, W, 3)
    assert np.abs(video - frame[None]).max() < 1e-5


def test_a_uniform_psi_moves_the_smoke_along_its_flow_and_buoyancy_lifts_it():
    frame = _frame()
    background = estimate_background(frame)
    rows = np.arange(H, dtype=np.float32)[:, None].repeat(W, axis=1)
    psi = 0.5 * (H - rows)  # u = 0.5 cells per step, rightwards
    settings = PhysicsGuideSettings(guidance=1.0, buoyancy=0.0, steps_per_frame=2, emission=0.0, decay=0.0)
    video = physics_guide_frames(frame, psi, 5, settings)
    row0, col0 = _smoke_centre(video[0], background)
    row4, col4 = _smoke_centre(video[4], background)
    assert 2.5 < col4 - col0 < 5.0 and abs(row4 - row0) < 0.5  # about 4 steps x 2 x 0.5 cells, walls slow it
    lifted = physics_guide_frames(
        frame, np.zeros((H, W), np.float32), 5, PhysicsGuideSettings(buoyancy=0.05, emission=0)
    )
    assert _smoke_centre(lifted[4], background)[0] < row0 - 0.3  # rows grow downwards: smoke rises


def test_the_source_keeps_emitting_while_the_smoke_decays():
    frame = _frame()
    background = estimate_background(frame)
    rows = np.arange(H, dtype=np.float32)[:, None].repeat(W, axis=1)
    psi = 0.5 * (H - rows)  # the smoke is blown rightwards, away from where it started
    excess = lambda video: np.linalg.norm(video - background, axis=-1)  # noqa: E731
    source = excess(frame) >= 0.4 * excess(frame).max()
    base = {"guidance": 1.0, "buoyancy": 0.0, "steps_per_frame": 2}
    blown = physics_guide_frames(frame, psi, 5, PhysicsGuideSettings(**base, emission=0.0, decay=0.0))
    emitting = physics_guide_frames(frame, psi, 5, PhysicsGuideSettings(**base, emission=0.5, decay=0.0))
    assert excess(emitting[4])[source].mean() > 1.5 * excess(blown[4])[source].mean()  # refilled at the source
    still = np.zeros((H, W), np.float32)
    fading = physics_guide_frames(frame, still, 5, PhysicsGuideSettings(buoyancy=0.0, emission=0.0, decay=0.05))
    ratio = excess(fading[4]).sum() / excess(frame).sum()
    assert abs(ratio - 0.95**16) < 0.02  # 4 frames x 4 steps of 5 % decay, nothing moves


def test_frame_0_is_the_first_frame_and_values_stay_in_range():
    frame = _frame("white", "black")
    rng = np.random.default_rng(0)
    video = physics_guide_frames(frame, rng.normal(size=(16, 16)).astype(np.float32), 4)
    assert np.array_equal(video[0], frame) and 0.0 <= video.min() and video.max() <= 1.0


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"steps_per_frame": 0}, "steps_per_frame: expected an integer in \\[1, 64\\]"),
        ({"guidance": 2.0}, "guidance: expected a number in \\[0.0, 1.0\\]"),
        ({"buoyancy": float("nan")}, "buoyancy: expected a finite number"),
        ({"emission": 1.5}, "emission: expected a number in \\[0.0, 1.0\\]"),
        ({"decay": -0.1}, "decay: expected a number in \\[0.0, 1.0\\]"),
        ({"wind": 1.0}, "expected keys from"),
    ],
)
def test_bad_settings_are_named(values, match):
    with pytest.raises(ValueError, match=match):
        PhysicsGuideSettings.from_dict(values)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="expected a first frame \\(H, W, 3\\)"):
        physics_guide_frames(np.zeros((H, W)), np.zeros((H, W)), 3)
    with pytest.raises(ValueError, match="expected num_frames >= 1"):
        physics_guide_frames(np.zeros((H, W, 3)), np.zeros((H, W)), 0)
