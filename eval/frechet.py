"""Fréchet distance between Gaussians fitted to two feature sets (Heusel et al. 2017; Unterthiner et al. 2018).

d² = |mu1 - mu2|² + Tr(S1 + S2 - 2 (S1 S2)^{1/2}), with `scipy.linalg.sqrtm` and the usual
safeguards of the FID/FVD reference code: if the matrix square root is not finite (near-singular
covariances, e.g. fewer samples than feature dimensions), eps·I is added to both covariances;
a small imaginary part from round-off is dropped, a large one is an error.

`frechet_distance_lowrank` computes the same quantity from the features themselves without
sqrtm: with centred features A1 (N1, D), A2 (N2, D), the non-zero eigenvalues of S1 S2 are the
squared singular values of A1 A2^T / sqrt((N1 - 1)(N2 - 1)), so Tr (S1 S2)^{1/2} is that
matrix's nuclear norm. It is exact and fast (used for bootstrap resamples).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg


SQRTM_EPS = 1e-6  # ridge added to both covariances when sqrtm(S1 S2) is not finite
IMAG_ATOL = 1e-3  # largest |imaginary part| on the diagonal of sqrtm(S1 S2) that counts as round-off


def feature_statistics(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (D,) and unbiased covariance (D, D) of features (N, D), in float64."""
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or features.shape[0] < 2:
        raise ValueError(f"feature_statistics: expected (N >= 2, D) features, got shape {features.shape}")
    if not np.all(np.isfinite(features)):
        raise ValueError("feature_statistics: expected finite features, got NaN or Inf")
    return features.mean(axis=0), np.cov(features, rowvar=False)


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray) -> float:
    """Squared Fréchet (2-Wasserstein) distance between N(mu1, sigma1) and N(mu2, sigma2)."""
    mu1, mu2 = np.atleast_1d(np.asarray(mu1, np.float64)), np.atleast_1d(np.asarray(mu2, np.float64))
    sigma1, sigma2 = np.atleast_2d(np.asarray(sigma1, np.float64)), np.atleast_2d(np.asarray(sigma2, np.float64))
    d = mu1.shape[0]
    if mu2.shape != (d,) or sigma1.shape != (d, d) or sigma2.shape != (d, d):
        raise ValueError(
            "frechet_distance: expected mu (D,) and sigma (D, D) for both sets, got "
            f"{mu1.shape}, {sigma1.shape}, {mu2.shape}, {sigma2.shape}"
        )
    diff = mu1 - mu2
    with warnings.catch_warnings():  # singular products are expected (N < D); finiteness is checked below
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(sigma1 @ sigma2)
        if not np.all(np.isfinite(covmean)):
            offset = np.eye(d) * SQRTM_EPS
            covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
        if not np.all(np.isfinite(covmean)):
            raise ValueError("frechet_distance: sqrtm(S1 S2) is not finite even after adding eps*I")
    if np.iscomplexobj(covmean):
        max_imag = float(np.max(np.abs(np.diagonal(covmean).imag)))
        if max_imag > IMAG_ATOL:
            raise ValueError(f"frechet_distance: sqrtm(S1 S2) has an imaginary component {max_imag:.3g} > {IMAG_ATOL}")
        covmean = covmean.real
    dist = float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))
    # Round-off can make d² of (nearly) identical sets slightly negative; d² >= 0 by definition.
    return max(dist, 0.0)


def frechet_distance_from_features(features1: np.ndarray, features2: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to two feature sets (N1, D) and (N2, D).

    When N1 + N2 <= D both covariances and the mean difference live in the span of the centred
    features and the mean difference; everything is expressed in an orthonormal basis of that
    span first (exact: traces and Tr sqrt(S1 S2) are invariant), so sqrtm runs on a small matrix.
    """
    mu1, s1 = feature_statistics(features1)
    mu2, s2 = feature_statistics(features2)
    f1, f2 = np.asarray(features1, np.float64), np.asarray(features2, np.float64)
    if len(f1) + len(f2) <= f1.shape[1]:
        span = np.concatenate([f1 - mu1, f2 - mu2, (mu1 - mu2)[None]]).T  # (D, N1 + N2 + 1)
        q, _ = np.linalg.qr(span)  # (D, K) orthonormal
        return frechet_distance(q.T @ mu1, q.T @ s1 @ q, q.T @ mu2, q.T @ s2 @ q)
    return frechet_distance(mu1, s1, mu2, s2)


def frechet_distance_lowrank(features1: np.ndarray, features2: np.ndarray) -> float:
    """Fréchet distance of (N1, D), (N2, D) feature sets via the nuclear norm of the centred cross product (no sqrtm)."""
    f1, f2 = np.asarray(features1, np.float64), np.asarray(features2, np.float64)
    if f1.ndim != 2 or f2.ndim != 2 or f1.shape[1] != f2.shape[1] or min(len(f1), len(f2)) < 2:
        raise ValueError(f"frechet_distance_lowrank: expected (N >= 2, D) feature sets, got {f1.shape} and {f2.shape}")
    mu1, mu2 = f1.mean(axis=0), f2.mean(axis=0)
    a1, a2 = f1 - mu1, f2 - mu2  # (N1, D), (N2, D)
    c1, c2 = len(f1) - 1, len(f2) - 1
    cross = a1 @ a2.T / np.sqrt(c1 * c2)  # (N1, N2)
    trace_sqrt = float(np.linalg.svd(cross, compute_uv=False).sum())
    diff = mu1 - mu2
    dist = float(diff @ diff + np.sum(a1 * a1) / c1 + np.sum(a2 * a2) / c2 - 2.0 * trace_sqrt)
    return max(dist, 0.0)
