"""Fréchet Video Distance on I3D features (Unterthiner et al. 2018), with a percentile bootstrap interval."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smoke_video.eval.frechet import frechet_distance_from_features, frechet_distance_lowrank


@dataclass(frozen=True)
class FVDResult:
    value: float  # FVD of the full sets
    ci_low: float | None  # lower end of the bootstrap interval (None when not computed)
    ci_high: float | None  # upper end of the bootstrap interval
    n_pred: int  # videos in the generated set
    n_ref: int  # videos in the reference set
    n_bootstrap: int  # bootstrap resamples used (0 = none)


def fvd(pred_features: np.ndarray, ref_features: np.ndarray) -> float:
    """FVD = Fréchet distance between Gaussians fitted to (N1, D) and (N2, D) video features."""
    return frechet_distance_from_features(pred_features, ref_features)


def fvd_with_bootstrap(
    pred_features: np.ndarray,
    ref_features: np.ndarray,
    n_bootstrap: int,
    rng: np.random.Generator,
    confidence: float = 0.95,
) -> FVDResult:
    """FVD (scipy sqrtm) plus a percentile bootstrap interval over `n_bootstrap` resamples of both sets (exact low-rank form)."""
    pred_features = np.asarray(pred_features, np.float64)
    ref_features = np.asarray(ref_features, np.float64)
    value = fvd(pred_features, ref_features)
    n1, n2 = len(pred_features), len(ref_features)
    if n_bootstrap <= 0:
        return FVDResult(value, None, None, n1, n2, 0)
    samples = []
    for _ in range(n_bootstrap):
        i1 = rng.integers(0, n1, size=n1)
        i2 = rng.integers(0, n2, size=n2)
        samples.append(frechet_distance_lowrank(pred_features[i1], ref_features[i2]))
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(samples, [alpha, 1.0 - alpha])
    return FVDResult(value, float(lo), float(hi), n1, n2, n_bootstrap)
