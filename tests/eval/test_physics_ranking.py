"""Every physics metric ranks simulated ground truth better than noise, shuffled frames and a frozen frame."""

import numpy as np
import pytest

from smoke_video.cli.main import main
from smoke_video.eval.physics import video_physics
from smoke_video.sim import scene_files as sf


# metric -> +1 when higher is better, -1 when lower is better (eval/report.py's arrows)
RANKED = {
    "motion_cosine": +1,
    "motion_residual": -1,
    "transport_residual": -1,
    "flicker_hf": -1,
    "flicker_total_hf": -1,
}


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """(video (F, H, W, 3) in [0, 1], psi (F, H, W)) of the first 17 stored frames of 3 tiny dataset scenes."""
    out = tmp_path_factory.mktemp("ds") / "tiny"
    assert main(["build-dataset", "--preset", "tiny", "--out", str(out), "--n-scenes", "3", "--quiet"]) == 0
    result = []
    for scene in sorted((out / "scenes").iterdir()):
        archive = sf.PngArchive(scene / "rgb.zip", rgb=True)
        video = np.stack([archive.frame(k) for k in range(17)]).astype(np.float32) / 255.0
        archive.close()
        psi = np.load(scene / "psi.npy")[:17].astype(np.float32) * np.load(scene / "psi_scale.npy")[:17, None, None]
        result.append((video, psi))
    return result


def test_every_physics_metric_ranks_ground_truth_first(clips):
    rng = np.random.default_rng(0)
    for video, psi in clips:
        order = rng.permutation(len(video))
        while np.any(order[1:] == order[:-1] + 1):  # no two frames kept in sequence
            order = rng.permutation(len(video))
        fakes = {
            "noise": rng.random(video.shape).astype(np.float32),
            "shuffled": video[order],
            "frozen": np.repeat(video[:1], len(video), axis=0),
        }
        truth = video_physics(video, psi)
        assert set(RANKED) <= set(truth), sorted(truth)
        for name, fake in fakes.items():
            other = video_physics(fake, psi)
            for metric, sign in RANKED.items():
                assert sign * (truth[metric] - other[metric]) > 0, (name, metric, truth[metric], other[metric])
