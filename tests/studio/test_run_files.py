"""A studio run's files (written per stage) and "Simulate from ψ" (the guided simulation)."""

import json

import cv2
import imageio.v3 as iio
import numpy as np
import PIL.Image
import pytest

from smoke_video.studio.errors import StudioInputError
from smoke_video.studio.run_files import new_run_dir, write_inputs, write_settings, write_stage
from smoke_video.studio.simulate_psi import simulate_from_psi
from smoke_video.studio.stages import GenerationSettings, StageResult


def stage_results() -> list[StageResult]:
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:32, 0:48].astype(np.float32)
    psi = StageResult(
        stage="psi",
        psi=(np.sin(y / 5) * np.cos(x / 7)).astype(np.float32),  # (H, W) physical
        psi_image=rng.random((32, 48, 3), dtype=np.float32),
        masked_sketch=(rng.random((32, 48)) > 0.9).astype(np.float32),
    )
    first = StageResult(**{**psi.__dict__, "stage": "first_frame", "first_frame": rng.random((32, 48, 3))})
    frames = np.stack([np.full((32, 48, 3), f / 4, np.float32) for f in range(5)])  # 5 distinct frames
    video = StageResult(**{**first.__dict__, "stage": "video", "frames": frames})
    return [psi, first, video]


def test_run_dirs_are_unique(tmp_path):
    assert len({new_run_dir(tmp_path) for _ in range(20)}) == 20


def test_each_stage_writes_its_files(tmp_path):
    run = new_run_dir(tmp_path)
    sketch = np.zeros((32, 48, 4), np.uint8)
    sketch[10:12, :, 3] = 255
    mask = np.zeros((32, 48), np.uint8)
    mask[:, 24:] = 255
    assert [p.name for p in write_inputs(run, sketch, mask)] == ["sketch.png", "erase_mask.png"]
    assert np.array_equal(np.asarray(PIL.Image.open(run / "sketch.png")), sketch)  # RGBA kept as drawn
    assert np.array_equal(cv2.imread(str(run / "erase_mask.png"), cv2.IMREAD_GRAYSCALE), mask)
    psi, first, video = stage_results()
    names = [p.name for result in (psi, first, video) for p in write_stage(run, result, fps=8)]
    assert names == ["psi.npy", "psi.png", "masked_sketch.png", "first_frame.png", "video.mp4", "video.gif"]
    assert all((run / n).stat().st_size > 0 for n in names)
    np.testing.assert_array_equal(np.load(run / "psi.npy"), psi.psi)
    assert cv2.imread(str(run / "psi.png")).shape == (32, 48, 3)
    mp4 = iio.imread(run / "video.mp4")
    assert mp4.shape == (5, 32, 48, 3)
    assert abs(float(mp4[-1].mean()) - 255.0) < 3 and float(mp4[0].mean()) < 3  # frames in order
    with PIL.Image.open(run / "video.gif") as gif:
        assert gif.n_frames == 5 and gif.info["duration"] == 120 and gif.info["loop"] == 0
    with pytest.raises(ValueError, match="expected a stage"):
        write_stage(run, StageResult(**{**psi.__dict__, "stage": "style"}), fps=8)


def test_settings_record_the_pipeline_and_its_weights(tmp_path):
    settings = GenerationSettings(prompt="smoke", seed=7, num_frames=4)
    path = write_settings(tmp_path, settings, "tiny", trained=False, fps=8)
    record = json.loads(path.read_text())
    assert record["prompt"] == "smoke" and record["seed"] == 7 and record["num_frames"] == 4
    assert record["pipeline"] == "tiny" and record["trained_weights"] is False and record["fps"] == 8


def test_simulate_from_psi_runs_the_guided_simulation(tmp_path):
    psi, *_ = stage_results()
    np.save(tmp_path / "psi.npy", psi.psi)
    files = simulate_from_psi(tmp_path / "psi.npy", tmp_path / "sim", size=16, frames=3, fps=8)
    assert [f.name for f in files] == ["smoke.mp4", "preview.mp4", "fields.npz", "scene.json"]
    assert iio.imread(files[0]).shape == (3, 16, 16, 3)  # the smoke alone, to play beside the generated video
    assert json.loads(files[3].read_text())["guide"]["psi"] == str(tmp_path / "psi.npy")


def test_simulate_from_psi_errors_are_readable(tmp_path):
    with pytest.raises(StudioInputError, match="generate first"):
        simulate_from_psi(tmp_path / "psi.npy", tmp_path / "sim")
    np.save(tmp_path / "psi.npy", np.zeros((8, 8), np.float32))
    with pytest.raises(StudioInputError, match="Simulate from ψ: --size: expected an integer >= 8, got 4"):
        simulate_from_psi(tmp_path / "psi.npy", tmp_path / "sim", size=4, frames=2)
