"""PSNR/SSIM agree with scikit-image; identical videos are handled."""

import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from smoke_video.eval.psnr_ssim import PSNR_CAP_DB, psnr_per_frame, psnr_video, ssim_per_frame, ssim_video


def _skimage(pred: torch.Tensor, ref: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    psnr, ssim = [], []
    for p, r in zip(pred, ref):
        p = p.permute(1, 2, 0).double().numpy()
        r = r.permute(1, 2, 0).double().numpy()
        psnr.append(peak_signal_noise_ratio(r, p, data_range=1.0))
        ssim.append(
            structural_similarity(
                r, p, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, channel_axis=-1
            )
        )
    return np.array(psnr), np.array(ssim)


def _structured(frames: int, h: int, w: int) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    video = []
    for t in range(frames):
        disc = (((yy - 0.5) ** 2 + (xx - 0.3 - 0.05 * t) ** 2) < 0.04).float()
        video.append(torch.stack([xx, disc, 0.5 * (yy + disc)]))
    return torch.stack(video).clamp(0, 1)  # (F, 3, H, W)


@pytest.mark.parametrize("kind", ["random", "structured"])
def test_psnr_ssim_match_scikit_image(kind):
    g = torch.Generator().manual_seed(0)
    if kind == "random":
        ref = torch.rand(4, 3, 33, 41, generator=g)
    else:
        ref = _structured(4, 40, 48)
    pred = (ref + 0.08 * torch.randn(ref.shape, generator=g) + 0.03).clamp(0, 1)
    psnr_ref, ssim_ref = _skimage(pred, ref)
    np.testing.assert_allclose(psnr_per_frame(pred, ref).numpy(), psnr_ref, rtol=1e-5)
    np.testing.assert_allclose(ssim_per_frame(pred, ref).numpy(), ssim_ref, atol=1e-5)
    assert psnr_video(pred, ref) == pytest.approx(psnr_ref.mean(), rel=1e-5)
    assert ssim_video(pred, ref) == pytest.approx(ssim_ref.mean(), abs=1e-5)


def test_identical_videos():
    video = _structured(3, 32, 32)
    assert ssim_video(video, video) == pytest.approx(1.0, abs=1e-6)
    psnr = psnr_per_frame(video, video)
    assert torch.all(psnr == PSNR_CAP_DB)  # documented cap, finite so mean/std work
    # a single differing frame lowers only that frame
    other = video.clone()
    other[1] = 1 - other[1]
    psnr = psnr_per_frame(other, video)
    assert psnr[0] == PSNR_CAP_DB and psnr[1] < 10.0


def test_shape_mismatch_is_a_clear_error():
    with pytest.raises(ValueError, match="same shape"):
        psnr_video(torch.zeros(2, 3, 16, 16), torch.zeros(2, 3, 16, 17))
