"""Dataset reader: the three sample kinds, their shapes, dtypes and ranges, and split separation."""

import json

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from smoke_video.psi_image import psi_to_condition_rgb, psi_to_rgb
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_build import build_dataset
from smoke_video.sim.dataset_config import preset_config
from smoke_video.sim.dataset_reader import SmokeDataset


CFG = preset_config(
    "tiny",
    height=32,
    width=24,  # non-square, so H and W cannot be swapped unnoticed
    n_scenes=5,
    n_frames=20,
    clip_start=6,
    clip_end=18,
    video_fps=16,
    sample_fps=8,  # stride 2
    sample_frames=4,
    pairs_per_scene=3,
    val_fraction=0.2,
    test_fraction=0.2,
    seed=3,
)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    path = tmp_path_factory.mktemp("data")
    build_dataset(CFG, path, progress=False)
    return path


def _train_scenes(root):
    lines = [json.loads(line) for line in (root / "manifest.jsonl").read_text().splitlines()]
    return [e for e in lines if e["split"] == "train"]


def test_sketch_to_psi_samples(root):
    ds = SmokeDataset(root, "sketch_to_psi", "train")
    scenes = _train_scenes(root)
    assert len(ds) == len(scenes) * CFG.clip_length
    x = ds[CFG.clip_length + 4]  # second scene, stored frame 4
    assert x["scene"] == scenes[1]["scene"] and x["frame"] == 4
    assert x["sketch"].shape == (1, 32, 24) and x["sketch"].dtype == torch.float32
    assert 0.0 <= x["sketch"].min() and 0.9 < x["sketch"].max() <= 1.0
    d = root / "scenes" / x["scene"]
    stored = np.load(d / "psi.npy")[4].astype(np.float32) * np.load(d / "psi_scale.npy")[4]
    np.testing.assert_allclose(x["psi"][0].numpy(), stored, rtol=1e-6)
    assert float(x["psi_scale"]) == pytest.approx(np.abs(stored).max(), rel=1e-3)
    assert x["psi_image"].shape == (3, 32, 24) and -1.0 <= x["psi_image"].min() <= x["psi_image"].max() <= 1.0
    expected = torch.from_numpy(psi_to_rgb(stored)).permute(2, 0, 1).float() / 127.5 - 1.0
    assert torch.allclose(x["psi_image"], expected, atol=2.0 / 127.5)
    assert ds.psi_abs_max >= float(x["psi_scale"])


def test_masked_sketch_to_frame_samples(root):
    ds = SmokeDataset(root, "masked_sketch_to_frame", "train")
    scenes = _train_scenes(root)
    assert len(ds) == len(scenes) * CFG.pairs_per_scene
    frames = [ds[i]["frame"] for i in range(CFG.pairs_per_scene)]
    assert frames == scenes[0]["pair_frames"]
    x = ds[0]
    assert x["masked_sketch"].shape == x["sketch"].shape == (1, 32, 24)
    assert torch.all(x["masked_sketch"] <= x["sketch"])
    assert x["first_frame"].shape == (3, 32, 24) and x["first_frame"].dtype == torch.float32
    assert -1.0 <= x["first_frame"].min() <= x["first_frame"].max() <= 1.0
    rgb = sf.PngArchive(root / "scenes" / x["scene"] / "rgb.zip", rgb=True).frame(x["frame"])
    assert torch.allclose(x["first_frame"], torch.from_numpy(rgb).permute(2, 0, 1).float() / 127.5 - 1.0)
    assert x["prompt"] == scenes[0]["prompt"] and "smoke" in x["prompt"]


def test_video_samples_and_batching(root):
    ds = SmokeDataset(root, "video", "train", window_step=3)
    span = (CFG.sample_frames - 1) * CFG.sample_stride + 1  # 7 stored frames
    starts = list(range(0, CFG.clip_length - span + 1, 3))  # [0, 3]
    assert len(ds) == len(_train_scenes(root)) * len(starts)
    x = ds[1]
    assert x["frame"] == 3
    scene, start = ds.locate(1)  # where a sample comes from, without reading it
    assert (ds.scenes[scene]["scene"], start) == (x["scene"], 3) and ds.locate(0)[1] == 0
    assert x["video"].shape == (4, 3, 32, 24) and x["psi"].shape == (4, 1, 32, 24)
    assert x["psi_image"].shape == (4, 3, 32, 24)
    assert torch.equal(x["first_frame"], x["video"][0])
    # frames are taken every `sample_stride` stored frames
    rgb = sf.PngArchive(root / "scenes" / x["scene"] / "rgb.zip", rgb=True)
    assert torch.allclose(x["video"][2], torch.from_numpy(rgb.frame(3 + 2 * 2)).permute(2, 0, 1).float() / 127.5 - 1)
    # one normalisation rule: each frame's psi image by its own max |psi|, the rule the pipelines use
    assert x["psi_scale"].shape == (4,)
    torch.testing.assert_close(x["psi_scale"], x["psi"].abs().amax(dim=(1, 2, 3)))
    expected = torch.from_numpy(psi_to_condition_rgb(x["psi"][:, 0].numpy())).permute(0, 3, 1, 2).float() / 127.5 - 1
    torch.testing.assert_close(x["psi_image"], expected)
    frame = 2
    own = torch.from_numpy(psi_to_rgb(x["psi"][frame, 0].numpy())).permute(2, 0, 1).float() / 127.5 - 1
    torch.testing.assert_close(x["psi_image"][frame], own)
    sketch = sf.PngArchive(root / "scenes" / x["scene"] / "sketch.zip", rgb=False)
    assert x["sketch"].shape == (4, 1, 32, 24)
    torch.testing.assert_close(x["sketch"][frame, 0], torch.from_numpy(sketch.frame(3 + 2 * frame)).float() / 255)
    batch = next(iter(DataLoader(ds, batch_size=2, num_workers=0)))
    assert batch["video"].shape == (2, 4, 3, 32, 24) and len(batch["prompt"]) == 2


def test_splits_are_disjoint(root):
    scenes = {
        s: {x["scene"] for x in SmokeDataset(root, "masked_sketch_to_frame", s)} for s in ("train", "val", "test")
    }
    assert all(scenes[s] for s in scenes)
    assert scenes["train"].isdisjoint(scenes["val"] | scenes["test"]) and scenes["val"].isdisjoint(scenes["test"])
    assert len(scenes["train"] | scenes["val"] | scenes["test"]) == CFG.n_scenes


def test_bad_arguments_and_corruption(root, tmp_path):
    with pytest.raises(ValueError, match="kind"):
        SmokeDataset(root, "optical_flow")
    with pytest.raises(ValueError, match="split"):
        SmokeDataset(root, "video", "holdout")
    with pytest.raises(FileNotFoundError, match="manifest"):
        SmokeDataset(tmp_path, "video")
    SmokeDataset(root, "video", verify=True)  # intact
    import shutil

    shutil.copytree(root, tmp_path / "copy")
    scene = _train_scenes(root)[0]["scene"]
    path = tmp_path / "copy/scenes" / scene / "psi_scale.npy"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        SmokeDataset(tmp_path / "copy", "video", verify=True)


def test_scene_file_cache_is_bounded(root, monkeypatch):
    from smoke_video.sim import dataset_reader

    ds = SmokeDataset(root, "masked_sketch_to_frame", "train")
    expected = [ds[i]["first_frame"] for i in range(len(ds))]
    monkeypatch.setattr(dataset_reader, "OPEN_SCENES", 1)
    small = SmokeDataset(root, "masked_sketch_to_frame", "train")
    for i in [*range(len(small)), 0]:  # revisit scene 0 after it was evicted
        assert torch.equal(small[i]["first_frame"], expected[i])
        assert len(small._open) == 1


def test_video_span_longer_than_the_clip_is_an_error(root):
    with pytest.raises(ValueError, match="span"):
        SmokeDataset(root, "video", sample_frames=CFG.clip_length, sample_stride=2)
