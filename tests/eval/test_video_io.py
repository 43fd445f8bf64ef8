"""Video readers (npz, npy, gif, mp4, frame folders), name matching, and the feature cache."""

import imageio.v3 as iio
import numpy as np
import pytest

from smoke_video.eval.feature_cache import FeatureCache
from smoke_video.eval.video_io import content_digest, list_videos, read_psi, read_video


@pytest.fixture
def video():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:32, 0:48]
    frames = [np.stack([(xx * 5 + 8 * t) % 256, (yy * 7) % 256, np.full_like(xx, 40 * (t % 3))], -1) for t in range(6)]
    return (np.stack(frames) + rng.integers(0, 3, (6, 32, 48, 3))).clip(0, 255).astype(np.uint8)  # (F, H, W, 3)


def test_readers_round_trip(tmp_path, video):
    np.savez(tmp_path / "a.npz", video=video)
    np.save(tmp_path / "b.npy", video.astype(np.float32) / 255.0)
    np.savez(tmp_path / "c.npz", video.transpose(0, 3, 1, 2))  # (F, C, H, W), unnamed array
    iio.imwrite(tmp_path / "d.gif", video)
    (tmp_path / "e").mkdir()
    for i, frame in enumerate(video):
        iio.imwrite(tmp_path / "e" / f"frame{i}.png", frame)
    expected = video.astype(np.float32) / 255.0
    for name in ("a.npz", "b.npy", "c.npz", "e"):
        np.testing.assert_allclose(read_video(tmp_path / name), expected, atol=1e-6, err_msg=name)
    gif = read_video(tmp_path / "d.gif")
    assert gif.shape == expected.shape and np.abs(gif - expected).mean() < 0.05  # gif palette quantisation
    assert set(list_videos(tmp_path)) == {"a", "b", "c", "d", "e"}


def test_mp4_round_trip(tmp_path, video):
    iio.imwrite(tmp_path / "v.mp4", video, fps=8, codec="libx264", macro_block_size=16)
    out = read_video(tmp_path / "v.mp4")
    assert out.shape[0] == len(video) and out.shape[-1] == 3 and out.dtype == np.float32


def test_frame_folder_natural_order(tmp_path):
    (tmp_path / "v").mkdir()
    for i in (0, 1, 2, 10):
        iio.imwrite(tmp_path / "v" / f"f{i}.png", np.full((16, 16, 3), i * 20, np.uint8))
    np.testing.assert_allclose(read_video(tmp_path / "v")[:, 0, 0, 0] * 255, [0, 20, 40, 200], atol=1e-4)


def test_errors(tmp_path, video):
    np.savez(tmp_path / "a.npz", video=video)
    iio.imwrite(tmp_path / "a.gif", video)
    with pytest.raises(ValueError, match=r"duplicates: a \(a\.gif, a\.npz\)"):
        list_videos(tmp_path)
    np.save(tmp_path / "bad.npy", np.full((2, 8, 8), 3.0, np.float32))
    with pytest.raises(
        ValueError, match=r"expected float values in \[0, 1\] \(or diffusers' \[-1, 1\]\), got range \[3, 3\]"
    ):
        read_video(tmp_path / "bad.npy")
    np.save(tmp_path / "psi.npy", np.zeros((4,), np.float32))
    with pytest.raises(ValueError, match="stream function"):
        read_psi(tmp_path / "psi.npy")


def test_feature_cache_keys(tmp_path, video):
    np.savez(tmp_path / "a.npz", video=video)
    digest = content_digest(tmp_path / "a.npz")
    cache = FeatureCache(tmp_path / "cache")
    assert cache.get(digest, "i3d:x") is None
    cache.put(digest, "i3d:x", np.arange(4.0))
    np.testing.assert_array_equal(cache.get(digest, "i3d:x"), np.arange(4.0))
    assert cache.get(digest, "i3d:y") is None  # another extractor identity
    np.savez(tmp_path / "a.npz", video=video[::-1])
    assert content_digest(tmp_path / "a.npz") != digest  # edited content -> another key
    assert (cache.hits, cache.misses) == (1, 2)
    assert FeatureCache(None).get(digest, "i3d:x") is None
