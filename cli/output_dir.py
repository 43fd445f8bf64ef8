"""Checking a CLI output directory up front, so a bad path is a one-line error before any work."""

from __future__ import annotations

import os
from pathlib import Path

from smoke_video.cli.errors import CLIError


def prepare_output_dir(path: str, flag: str = "--out") -> Path:
    """Create directory `path` if needed and prove it writable; else raise CLIError naming `flag`."""
    if not path:
        raise CLIError(f"{flag}: expected a directory path, got {path!r}")
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise CLIError(f"{flag}: expected a writable directory, got {str(path)!r} ({err.strerror or err})") from None
    return path


def check_output_dir(path: str, flag: str = "--out") -> Path:
    """Prove that directory `path` can be created (or written) without creating it; else CLIError naming `flag`.

    For commands that must leave nothing behind when they fail later (e.g. on a missing weight file).
    """
    if not path:
        raise CLIError(f"{flag}: expected a directory path, got {path!r}")
    target = Path(path)
    existing = target
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise CLIError(f"{flag}: expected a writable directory, got {str(target)!r} ({existing} is a file)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CLIError(f"{flag}: expected a writable directory, got {str(target)!r} ({existing} is not writable)")
    if existing == target:  # it exists: prove it by writing, as prepare_output_dir does
        return prepare_output_dir(path, flag)
    return target
