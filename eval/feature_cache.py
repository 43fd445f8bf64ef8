"""On-disk cache of per-video features keyed by the video's content hash and the extractor's identity."""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import numpy as np

from smoke_video.atomic import atomic_write_bytes


class FeatureCache:
    """`get(digest, extractor_id)` / `put(...)` of float arrays as .npy files in `root` (None = disabled)."""

    def __init__(self, root: str | os.PathLike | None) -> None:
        self.root = Path(root) if root is not None else None
        self.hits = 0
        self.misses = 0

    def _path(self, content_digest: str, extractor_id: str) -> Path:
        key = hashlib.sha256(f"{content_digest}\n{extractor_id}".encode()).hexdigest()[:40]
        return self.root / key[:2] / f"{key}.npy"

    def get(self, content_digest: str, extractor_id: str) -> np.ndarray | None:
        if self.root is None:
            return None
        path = self._path(content_digest, extractor_id)
        if path.is_file():
            try:
                value = np.load(path, allow_pickle=False)
            except (OSError, ValueError):
                value = None  # unreadable entry: recompute and overwrite
            if value is not None:
                self.hits += 1
                return value
        self.misses += 1
        return None

    def put(self, content_digest: str, extractor_id: str, value: np.ndarray) -> None:
        if self.root is None:
            return
        buf = io.BytesIO()
        np.save(buf, np.asarray(value), allow_pickle=False)
        atomic_write_bytes(self._path(content_digest, extractor_id), buf.getvalue())
