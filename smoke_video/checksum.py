"""sha256 of files: the one helper behind dataset checksums, evaluation cache keys and weight identifiers."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable


_CHUNK = 1 << 20


def _update(digest: hashlib._Hash, path: str | os.PathLike) -> None:
    with open(path, "rb") as fh:
        while block := fh.read(_CHUNK):
            digest.update(block)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    _update(digest, path)
    return digest.hexdigest()


def sha256_named_files(paths: Iterable[str | os.PathLike]) -> str:
    """Hex sha256 of files' (name, bytes) pairs in the given order: a folder's content, renames included."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(os.path.basename(os.fspath(path)).encode() + b"\0")
        _update(digest, path)
    return digest.hexdigest()
