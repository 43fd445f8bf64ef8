"""Fréchet distance: closed form for Gaussians, symmetry, growth with a mean shift, low-rank form."""

import numpy as np
import pytest

from smoke_video.eval.frechet import (
    IMAG_ATOL,
    SQRTM_EPS,
    frechet_distance,
    frechet_distance_from_features,
    frechet_distance_lowrank,
)
from smoke_video.eval.fvd import fvd_with_bootstrap


def _trace_sqrt_2x2(m: np.ndarray) -> float:
    # For a 2x2 matrix with non-negative real eigenvalues: Tr sqrt(M) = sqrt(tr M + 2 sqrt(det M)).
    return float(np.sqrt(np.trace(m) + 2.0 * np.sqrt(np.linalg.det(m))))


def test_closed_form_diagonal():
    mu1, mu2 = np.array([0.0, 1.0, -2.0]), np.array([1.0, 1.0, 0.5])
    a, b = np.array([1.0, 4.0, 0.25]), np.array([9.0, 1.0, 0.25])
    expected = np.sum((mu1 - mu2) ** 2) + np.sum((np.sqrt(a) - np.sqrt(b)) ** 2)
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(expected, rel=1e-10)


def test_closed_form_non_commuting():
    theta = 0.7
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    s1 = np.diag([2.0, 0.5])
    s2 = rot @ np.diag([3.0, 0.2]) @ rot.T
    mu1, mu2 = np.array([0.3, -0.1]), np.array([-0.2, 0.4])
    root1 = np.diag(np.sqrt([2.0, 0.5]))
    expected = np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2) - 2 * _trace_sqrt_2x2(root1 @ s2 @ root1)
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(expected, rel=1e-10)


def test_symmetric_zero_and_grows_with_shift():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 8))
    y = rng.standard_normal((150, 8)) @ rng.standard_normal((8, 8)) * 0.5
    assert frechet_distance_from_features(x, y) == pytest.approx(frechet_distance_from_features(y, x), rel=1e-8)
    assert frechet_distance_from_features(x, x) == pytest.approx(0.0, abs=1e-8)
    dists = [frechet_distance_from_features(x, x + shift) for shift in (0.0, 0.5, 1.0, 2.0)]
    assert dists[0] == pytest.approx(0.0, abs=1e-8)
    assert all(b > a for a, b in zip(dists, dists[1:]))
    assert dists[2] == pytest.approx(8 * 1.0**2, rel=1e-6)  # a pure shift adds |shift|^2 per dimension


def test_rank_deficient_sets_and_lowrank_form_agree():
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal((5, 64)), rng.standard_normal((7, 64)) + 0.3  # N < D: singular covariances
    ref = frechet_distance_from_features(x, y)  # sqrtm in the projected span
    full = frechet_distance(x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False))  # sqrtm in D dims
    assert np.isfinite(ref) and ref == pytest.approx(full, rel=1e-4)
    assert frechet_distance_lowrank(x, y) == pytest.approx(ref, rel=1e-4)
    full_x, full_y = rng.standard_normal((80, 6)), rng.standard_normal((90, 6)) * 2
    assert frechet_distance_lowrank(full_x, full_y) == pytest.approx(
        frechet_distance_from_features(full_x, full_y), rel=1e-8
    )


def test_bootstrap_interval_brackets_a_shift():
    rng = np.random.default_rng(2)
    x, y = rng.standard_normal((40, 4)), rng.standard_normal((40, 4)) + 1.0
    res = fvd_with_bootstrap(x, y, 50, np.random.default_rng(0))
    far = fvd_with_bootstrap(x, y + 2.0, 50, np.random.default_rng(0))  # true distance 36 instead of 4
    assert res.n_bootstrap == 50 and res.ci_low < res.ci_high
    assert res.ci_low < 4.0 * 1.5 and res.ci_high > 4.0 * 0.5
    assert far.ci_low > res.ci_high
    assert fvd_with_bootstrap(x, y, 0, np.random.default_rng(0)).ci_low is None


def test_bad_shapes():
    with pytest.raises(ValueError, match="expected mu"):
        frechet_distance(np.zeros(2), np.eye(3), np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="N >= 2"):
        frechet_distance_from_features(np.zeros((1, 3)), np.zeros((4, 3)))


def test_sqrtm_safeguards(monkeypatch):
    import scipy.linalg

    real_sqrtm = scipy.linalg.sqrtm
    s1, s2 = np.diag([1.0, 4.0]), np.diag([9.0, 1.0])
    closed_form = float(np.sum((np.sqrt([1.0, 4.0]) - np.sqrt([9.0, 1.0])) ** 2))
    calls = []

    def not_finite_once(m, *args, **kwargs):
        calls.append(np.array(m))
        return np.full_like(m, np.inf) if len(calls) == 1 else real_sqrtm(m)

    monkeypatch.setattr(scipy.linalg, "sqrtm", not_finite_once)
    assert frechet_distance(np.zeros(2), s1, np.zeros(2), s2) == pytest.approx(closed_form, abs=1e-5)
    eps = np.eye(2) * SQRTM_EPS  # the retry adds eps*I to both covariances
    assert len(calls) == 2 and np.allclose(calls[1], (s1 + eps) @ (s2 + eps), rtol=0, atol=1e-12)

    monkeypatch.setattr(scipy.linalg, "sqrtm", lambda m, *a, **k: real_sqrtm(m) + 0.5 * IMAG_ATOL * 1j)
    assert frechet_distance(np.zeros(2), s1, np.zeros(2), s2) == pytest.approx(closed_form, rel=1e-10)  # round-off
    monkeypatch.setattr(scipy.linalg, "sqrtm", lambda m, *a, **k: real_sqrtm(m) + 2.0 * IMAG_ATOL * 1j)
    with pytest.raises(ValueError, match="imaginary component"):
        frechet_distance(np.zeros(2), s1, np.zeros(2), s2)
