"""Which test samples a pipeline-quality run uses, and which other sample each one is compared against.

Samples are spread evenly over a split's items (the reader orders them by scene, then frame), so n samples cover
as many scenes as the split has. Each sample's partner - the "another clip" of the baselines and of the
shuffled-ψ control - is the sample half the list away, moved on to the next sample from another scene when that
one shares the scene (with one scene in the split, partners are the same scene's frames farthest apart, and
the run says so).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from smoke_video.sim.dataset_reader import SmokeDataset


def spread_indices(n_items: int, n: int) -> list[int]:
    """`n` distinct indices evenly spread over range(n_items), first and last included (all of them if n >= n_items)."""
    if n_items < 1 or n < 1:
        raise ValueError(f"spread_indices: expected n_items >= 1 and n >= 1, got {n_items} and {n}")
    if n >= n_items:
        return list(range(n_items))
    return sorted({int(round(x)) for x in np.linspace(0, n_items - 1, n)})


def partner_indices(scenes: list[str]) -> list[int]:
    """For each sample, another sample's position: half the list away, preferring one from a different scene."""
    n = len(scenes)
    if n < 2:
        raise ValueError(f"partner_indices: expected at least 2 samples to pair, got {n}")
    partners = []
    for i in range(n):
        start = (i + n // 2) % n  # never i: 1 <= n // 2 < n
        candidates = [(start + k) % n for k in range(n)]
        other_scene = [j for j in candidates if j != i and scenes[j] != scenes[i]]
        partners.append(other_scene[0] if other_scene else next(j for j in candidates if j != i))
    return partners


def load_samples(root: str | Path, kind: str, split: str, n: int, **dataset_kwargs: Any) -> list[dict[str, Any]]:
    """`n` samples of `kind` spread over `split` (see `spread_indices`), as the reader serves them."""
    dataset = SmokeDataset(root, kind, split, **dataset_kwargs)
    if len(dataset) < 2:
        raise ValueError(
            f"load_samples: expected at least 2 {kind!r} samples in the {split!r} split of {str(root)!r}, got {len(dataset)}"
        )
    return [dataset[i] for i in spread_indices(len(dataset), n)]


def pairing_summary(scenes: list[str], partners: list[int]) -> dict[str, int]:
    """How many samples and scenes there are, and how many partners share their sample's scene."""
    return {
        "samples": len(scenes),
        "scenes": len(set(scenes)),
        "same_scene_partners": sum(scenes[i] == scenes[j] for i, j in enumerate(partners)),
    }
