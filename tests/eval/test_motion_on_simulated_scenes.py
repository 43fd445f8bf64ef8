"""Motion adherence on the simulator's own scenes: the dataset's ψ and the eval metric share one sign convention."""

import zipfile

import imageio.v3 as iio
import numpy as np

from smoke_video.cli.main import main
from smoke_video.eval.physics import video_physics


def test_dataset_psi_explains_its_own_video(tmp_path):
    out = tmp_path / "ds"
    assert main(["build-dataset", "--preset", "tiny", "--out", str(out), "--n-scenes", "2", "--quiet"]) == 0
    for scene in sorted((out / "scenes").iterdir()):
        with zipfile.ZipFile(scene / "rgb.zip") as zf:
            frames = np.stack([iio.imread(zf.read(n)) for n in sorted(zf.namelist())]).astype(np.float32) / 255.0
        psi = np.load(scene / "psi.npy").astype(np.float32) * np.load(scene / "psi_scale.npy")[:, None, None]
        forward = video_physics(frames, psi)  # (F, H, W, 3) video, (F, H, W) psi
        backward = video_physics(frames[::-1].copy(), psi)
        assert forward["motion_cosine"] > 0.3 and forward["motion_scale"] > 0, (scene.name, forward)
        assert backward["motion_cosine"] < -0.3, (scene.name, backward)
