"""video_fidelity: the video stage's measures against the truth, on renders whose answers are known."""

import numpy as np
import pytest

from smoke_video.eval.video_fidelity import video_fidelity
from smoke_video.eval.video_truth_quality import markdown_table, quality_rows


def _moving_blob(frames: int = 6, speed: float = 1.0, colour=(0.9, 0.2, 0.1)) -> np.ndarray:
    rows, cols = np.mgrid[0:48, 0:48]
    video = np.zeros((frames, 48, 48, 3), np.float32)
    for f in range(frames):
        alpha = np.exp(-((rows - 24.0) ** 2 + (cols - 14.0 - speed * f) ** 2) / 18.0)
        video[f] = alpha[..., None] * np.asarray(colour, np.float32)
    return video


def test_the_truth_against_itself_is_perfect():
    truth = _moving_blob()
    scores = video_fidelity(truth, truth)
    assert scores["psnr"] >= 99 and scores["ssim"] > 0.999
    assert scores["flow_direction"] > 0.99 and abs(scores["speed_ratio"] - 1.0) < 1e-6
    assert scores["colour_error"] == 0.0 and scores["frame0_psnr"] >= 99


def test_a_frozen_video_has_no_direction_and_no_speed():
    truth = _moving_blob()
    frozen = np.repeat(truth[:1], len(truth), axis=0)
    scores = video_fidelity(frozen, truth)
    assert scores["flow_direction"] == 0.0 and scores["speed_ratio"] == 0.0 and scores["psnr"] < 40


def test_half_the_speed_and_another_colour_are_measured():
    truth = _moving_blob(speed=2.0)
    slow = _moving_blob(speed=1.0)
    scores = video_fidelity(slow, truth)
    assert 0.3 < scores["speed_ratio"] < 0.7 and scores["flow_direction"] > 0.8
    green = _moving_blob(speed=2.0, colour=(0.2, 0.8, 0.3))
    assert video_fidelity(green, truth)["colour_error"] > 0.2


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="expected the truth's shape"):
        video_fidelity(_moving_blob(4), _moving_blob(6))


def test_the_table_and_the_rows_carry_the_targets():
    keys = ("psnr", "ssim", "flow_direction", "speed_ratio", "colour_error", "frame0_psnr")
    row = lambda p, f, s, c: dict(zip(keys, (p, 0.9, f, s, c, 40.0)))  # noqa: E731
    summary = {
        "frozen": row(27.0, 0.0, 0.0, 0.05),
        "advected guide": row(27.5, 0.9, 0.4, 0.04),
        "physics guide": row(28.0, 0.95, 1.0, 0.09),
        "autoencoder round trip": row(38.0, 0.99, 1.0, 0.01),
        "shipped (seed 0)": row(28.6, 0.93, 1.1, 0.07),
        "OMCM alone (seed 0)": row(27.0, 0.3, 0.2, 0.05),
        "motion off (seed 0)": row(27.0, 0.1, 0.1, 0.05),
    }
    assert "≥ 28.50" in markdown_table(summary)
    rows = quality_rows(summary, (0,), 1)
    assert [r.met for r in rows] == [True, True, True, True, True]


def test_the_extra_learned_rows_run_the_strength_and_steps_they_name():
    import torch

    from smoke_video.eval.video_truth_quality import VideoTruthConfig, learned_video, sampling_row

    class Recorder:
        def __call__(self, prompt, **kwargs):
            self.kwargs = kwargs
            return type("Out", (), {"frames": [np.zeros((2, 8, 8, 3), np.float32)]})()

    window = {"prompt": "smoke", "psi": torch.rand(1, 1, 8, 8), "first_frame": torch.rand(3, 8, 8) * 2 - 1}
    pipe, config = Recorder(), VideoTruthConfig(num_frames=2, num_inference_steps=25)
    for name, strength, steps in [("shipped", None, 25), ("strength 0.2", 0.2, 25), ("strength 1, 1 step", 1.0, 1)]:
        learned_video(name, pipe, window, 0, config)
        assert (pipe.kwargs["strength"], pipe.kwargs["num_inference_steps"]) == (strength, steps)
    learned_video("strength 0.5, 3 steps", pipe, window, 0, config)
    assert (pipe.kwargs["strength"], pipe.kwargs["num_inference_steps"]) == (0.5, 3)
    assert pipe.kwargs["residual_scale"] is None  # the U-Net's recorded default
    row = sampling_row(1.0, 1, 0.6)
    assert row == "strength 1, 1 step, residual 0.6" and sampling_row(0.5, 3) == "strength 0.5, 3 steps"
    learned_video(row, pipe, window, 0, config)
    assert (pipe.kwargs["strength"], pipe.kwargs["num_inference_steps"], pipe.kwargs["residual_scale"]) == (1, 1, 0.6)
    with pytest.raises(ValueError, match="expected one of"):
        learned_video("sharpest", pipe, window, 0, config)


def test_the_benchmarks_sampling_rows_parse_with_an_optional_residual_scale():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_video_stage.py"
    spec = importlib.util.spec_from_file_location("bench_video_stage", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.parse_sampling("1:1") == (1.0, 1, None)
    assert bench.parse_sampling("1:1:0.6") == (1.0, 1, 0.6)
    for bad in ("1", "1:0", "1:1:3", "1:1:0.5:2", "x:1"):
        with pytest.raises(SystemExit, match="--samplings: expected"):
            bench.parse_sampling(bad)
