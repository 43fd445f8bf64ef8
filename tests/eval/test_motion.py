"""Motion adherence against a known ψ; divergence and flicker on analytic cases."""

import cv2
import numpy as np
import pytest

from smoke_video.eval.motion import psi_flow_for_pairs, resample_flow
from smoke_video.eval.physics import PhysicsConfig, divergence_metrics, flicker_metrics, flow_divergence, video_physics
from smoke_video.psi_image import image_flow_from_psi


N = 64


def random_psi(rng: np.random.Generator, max_px_per_frame: float = 1.5) -> np.ndarray:
    """Sum of signed Gaussian vortices in a closed box, scaled so the fastest pixel moves `max_px_per_frame`."""
    yy, xx = np.mgrid[0:N, 0:N].astype(np.float64)
    psi = np.zeros((N, N))
    for _ in range(4):
        cy, cx = rng.uniform(0.2 * N, 0.8 * N, 2)
        s = rng.uniform(0.15 * N, 0.3 * N)
        psi += rng.choice([-1.0, 1.0]) * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))
    psi *= np.sin(np.pi * yy / N) * np.sin(np.pi * xx / N)  # psi = 0 on the walls (rows/cols 0 and N), as stored
    return (psi * max_px_per_frame / np.abs(image_flow_from_psi(psi)).max()).astype(np.float32)


def advect(psi: np.ndarray, rng: np.random.Generator, frames: int = 12) -> np.ndarray:
    """Textured smoke blob carried by ψ's flow: semi-Lagrangian backtrace with cv2.remap, RGB (F, H, W, 3)."""
    flow = image_flow_from_psi(psi)  # (H, W, 2) = (dx, drow) px/frame
    yy, xx = np.mgrid[0:N, 0:N].astype(np.float32)
    noise = cv2.GaussianBlur(rng.random((N, N)).astype(np.float32), (0, 0), 1.5)
    blob = np.exp(-((yy - N / 2) ** 2 + (xx - N / 2) ** 2) / (2 * (0.3 * N) ** 2))
    img = np.clip(blob * (0.3 + 1.4 * noise), 0, 1).astype(np.float32)
    out = [img]
    for _ in range(frames - 1):
        img = cv2.remap(img, xx - flow[..., 0], yy - flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        out.append(img)
    return np.repeat(np.stack(out)[..., None], 3, axis=-1)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    psi = random_psi(rng)
    return psi, random_psi(np.random.default_rng(5)), advect(psi, rng)


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_motion_adherence_high_for_true_psi_low_otherwise(scene, method):
    psi, other, video = scene
    cfg = PhysicsConfig(flow_method=method)
    good = video_physics(video, psi[None], cfg)
    wrong = video_physics(video, other[None], cfg)
    backwards = video_physics(video[::-1].copy(), psi[None], cfg)
    assert good["motion_cosine"] > 0.8
    assert wrong["motion_cosine"] < 0.3
    assert backwards["motion_cosine"] < -0.5
    assert good["motion_scale"] > 0 > backwards["motion_scale"]
    assert good["motion_epe"] < wrong["motion_epe"]


def test_psi_resolution_and_time_broadcast(scene):
    psi, _, video = scene
    small = psi[::2, ::2] / 4.0  # the coarse grid's corner nodes; ψ scales with (cells)^2
    full = video_physics(video, psi[None])
    half = video_physics(video, small[None])
    per_frame = video_physics(video, np.repeat(psi[None], len(video), axis=0))
    assert half["motion_cosine"] == pytest.approx(full["motion_cosine"], abs=0.02)
    assert half["motion_scale"] == pytest.approx(full["motion_scale"], rel=0.05)
    assert per_frame["motion_cosine"] == pytest.approx(full["motion_cosine"], abs=1e-6)
    coarse = resample_flow(image_flow_from_psi(small[None]), N, N)[0]
    fine = image_flow_from_psi(psi)
    inner = (slice(4, -4), slice(4, -4))
    np.testing.assert_allclose(coarse[inner], fine[inner], atol=0.1 * np.abs(fine).max())
    with pytest.raises(ValueError, match="1, 11 or 12 frames"):
        psi_flow_for_pairs(np.zeros((5, N, N), np.float32), 12, N, N)
    with pytest.raises(ValueError, match="aspect ratio"):
        psi_flow_for_pairs(np.zeros((1, 32, 16), np.float32), 12, N, N)


def test_divergence_of_analytic_flows():
    yy, xx = np.mgrid[0:32, 0:32].astype(np.float64)
    expand = np.stack([0.1 * (xx - 16), 0.1 * (yy - 16)], axis=-1)[None]  # div = 0.2 everywhere
    np.testing.assert_allclose(flow_divergence(expand), 0.2, atol=1e-12)
    psi = np.sin(xx / 5.0) * np.cos(yy / 7.0)
    rot = image_flow_from_psi(psi)[None].astype(np.float64)
    mask = np.zeros((1, 32, 32), bool)
    mask[:, 4:-4, 4:-4] = True
    assert divergence_metrics(expand, mask)["div_ratio"] == pytest.approx(np.sqrt(2.0), rel=1e-6)
    assert divergence_metrics(rot, mask)["div_ratio"] < 0.05


def test_flicker():
    rng = np.random.default_rng(0)
    static = np.repeat((rng.random((1, 32, 32)) * 40).astype(np.uint8), 6, axis=0)
    mask = np.zeros(static.shape, bool)
    still = flicker_metrics(static, mask)
    assert still["flicker_bg"] == 0 and still["flicker_total"] == 0 and still["flicker_total_hf"] == 0
    flicker = static.copy()
    flicker[1::2] += 20  # background brightness toggles every frame
    f = flicker_metrics(flicker, mask)
    assert f["flicker_bg"] == pytest.approx(20 / 255) and f["flicker_total"] == pytest.approx(20 / 255)
    ramp = np.stack([static[0] + 3 * t for t in range(6)]).astype(
        np.uint8
    )  # steady brightening: no high-frequency flicker
    assert flicker_metrics(ramp, mask)["flicker_total_hf"] == pytest.approx(0.0, abs=1e-12)


def _textured_disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    """Smooth-noise texture inside a disc at the image centre, black outside: (N, N) float32."""
    yy, xx = np.mgrid[0:N, 0:N].astype(np.float32)
    noise = cv2.GaussianBlur(rng.random((N, N)).astype(np.float32), (0, 0), 1.5)
    disc = ((yy - N / 2 + 0.5) ** 2 + (xx - N / 2 + 0.5) ** 2 < radius**2).astype(np.float32)
    return np.clip(disc * (0.35 + 1.3 * (noise - noise.mean()) / noise.std() * 0.2), 0, 1)


def _rgb(frames: list[np.ndarray]) -> np.ndarray:
    return np.repeat(np.stack(frames)[..., None], 3, axis=-1)  # (F, H, W, 3)


def test_motion_axes_and_signs_translation():
    """Smoke moving right on screen is u > 0 (psi = -row, image layout); moving up is v > 0 (psi = -col)."""
    img = _textured_disc(np.random.default_rng(3), 0.25 * N)
    row, col = np.mgrid[0:N, 0:N].astype(np.float32)
    # (dx, drow) px/frame, the psi of that motion, and the psi of the same speed along the other axis
    for shift, psi, swapped in (((1.0, 0.0), -row, -col), ((0.0, -1.0), -col, -row)):  # right, then up
        frames = [
            cv2.warpAffine(img, np.float32([[1, 0, t * shift[0]], [0, 1, t * shift[1]]]), (N, N)) for t in range(8)
        ]
        video = _rgb(frames)
        true = video_physics(video, psi[None])
        assert true["motion_cosine"] > 0.9 and true["motion_scale"] == pytest.approx(1.0, rel=0.2)
        assert video_physics(video, -psi[None])["motion_cosine"] < -0.9  # sign flip
        assert abs(video_physics(video, swapped[None])["motion_cosine"]) < 0.2  # axis swap


def test_motion_axes_and_signs_rotation():
    """Counter-clockwise rotation on screen (cv2 angle > 0) is psi = -omega r^2 / 2 with y up."""
    img = _textured_disc(np.random.default_rng(4), 0.4 * N)
    omega_deg = 3.0
    centre = (N / 2 - 0.5, N / 2 - 0.5)
    frames = [cv2.warpAffine(img, cv2.getRotationMatrix2D(centre, omega_deg * t, 1.0), (N, N)) for t in range(8)]
    video = _rgb(frames)
    row, col = np.mgrid[0:N, 0:N].astype(np.float32)
    psi_ccw = -0.5 * np.deg2rad(omega_deg) * ((row - centre[1]) ** 2 + (col - centre[0]) ** 2)
    ccw = video_physics(video, psi_ccw[None])
    assert ccw["motion_cosine"] > 0.8 and ccw["motion_scale"] == pytest.approx(1.0, rel=0.25)
    assert video_physics(video, -psi_ccw[None])["motion_cosine"] < -0.8  # clockwise
    # a flipped vertical flow component turns the rotation into a shear: no agreement either way
    mirrored = -0.5 * np.deg2rad(omega_deg) * ((row - centre[1]) ** 2 - (col - centre[0]) ** 2)
    assert abs(video_physics(video, mirrored[None])["motion_cosine"]) < 0.3
