"""eval reads what our tools write: dataset scenes (by split), simulate and generate output folders, rgb.zip."""

import json
import shutil

import numpy as np
import pytest

from smoke_video.cli.main import main
from smoke_video.eval.video_io import folder_kind, list_psi, list_videos, read_psi, read_video
from smoke_video.sim import scene_files as sf


SMALL = ["--size=32", "--n-scenes=3", "--n-frames=14", "--clip-start=2", "--clip-end=14", "--sample-frames=3"]
SMALL += ["--pairs-per-scene=2", "--val-fraction=0.34", "--test-fraction=0.34", "--quiet"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("our") / "data"
    assert main(["build-dataset", f"--out={root}", *SMALL]) == 0
    return root


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "seed1"
    assert main(["simulate", "--size=17", "--frames=5", "--seed=1", f"--out={out}", "--quiet"]) == 0
    return out


def test_a_dataset_lists_its_split_by_scene(data):
    manifest = [json.loads(line) for line in (data / "manifest.jsonl").read_text().splitlines()]
    for split in ("train", "val", "test"):
        entries = list_videos(data, split)
        assert sorted(entries) == sorted(e["scene"] for e in manifest if e["split"] == split)
        assert sorted(list_psi(data, split)) == sorted(entries)
    with pytest.raises(ValueError, match="expected a split"):
        list_videos(data)


def test_a_scene_reads_as_its_stored_frames_and_psi(data):
    (name, entry), *_ = list_videos(data, "test").items()
    video = read_video(entry.path)  # (F, H, W, 3)
    archive = sf.PngArchive(entry.path / "rgb.zip", rgb=True)
    assert video.shape == (12, 32, 32, 3)
    np.testing.assert_allclose(video[5], archive.frame(5) / 255.0, atol=1e-6)
    np.testing.assert_allclose(read_video(entry.path / "rgb.zip"), video)  # the zip on its own too
    psi = read_psi(entry.path)
    stored = np.load(entry.path / "psi.npy").astype(np.float32) * np.load(entry.path / "psi_scale.npy")[:, None, None]
    np.testing.assert_allclose(psi, stored, rtol=1e-6)
    assert folder_kind(entry.path) == "scene"


def test_simulate_outputs_read_as_the_smoke_panel(sim, tmp_path):
    with np.load(sim / "fields.npz") as z:
        rgb, psi = z["rgb"], z["psi"]
    np.testing.assert_allclose(read_video(sim), rgb / 255.0, atol=1e-6)  # fields.npz rgb, not the 3-panel preview
    np.testing.assert_allclose(read_video(sim / "fields.npz"), rgb / 255.0, atol=1e-6)
    np.testing.assert_allclose(read_psi(sim), psi)
    only_preview = tmp_path / "runs" / "p"
    only_preview.mkdir(parents=True)
    for name in ("preview.mp4", "scene.json"):
        shutil.copy(sim / name, only_preview / name)
    panel = read_video(only_preview)  # no fields.npz: the left third of the preview, cropped to the grid
    assert panel.shape == (5, 17, 17, 3)
    assert np.abs(panel - rgb / 255.0).mean() < 0.05  # H.264 is lossy
    assert sorted(list_videos(tmp_path / "runs")) == ["p"]


def test_generate_outputs_are_named_by_folder(tmp_path):
    from smoke_video.video_file import write_mp4

    for name in ("s00001", "s00002"):
        folder = tmp_path / "ours" / name
        folder.mkdir(parents=True)
        write_mp4(folder / "video.mp4", np.full((4, 16, 16, 3), 100, np.uint8), 8)
        np.save(folder / "psi.npy", np.ones((16, 16), np.float32))
        (folder / "generate.json").write_text("{}")
        for png in ("psi.png", "first_frame.png", "masked_sketch.png"):
            (folder / png).write_bytes(b"")  # intermediates do not make it a folder of frames
    entries = list_videos(tmp_path / "ours")
    assert sorted(entries) == ["s00001", "s00002"] and folder_kind(entries["s00001"].path) == "generate"
    assert read_video(entries["s00001"].path).shape == (4, 16, 16, 3)
    assert read_psi(entries["s00001"].path).shape == (1, 16, 16)


def test_eval_against_a_dataset_split_with_its_own_psi(data, tmp_path, capsys):
    """The dataset's test scenes evaluated against themselves: perfect PSNR, and psi taken from the dataset."""
    out = tmp_path / "eval"
    argv = ["eval", f"--ref={data}", "--split=test", f"--pred=gt={data}", "--metrics=psnr,physics"]
    assert main([*argv, f"--out={out}", "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["methods"]["gt"]["PSNR"]["mean"] == 100.0 and summary["methods"]["gt"]["n_videos"] == 1
    assert summary["methods"]["gt"]["physics"]["motion_cosine"]["n"] == 1  # the dataset's psi was used
