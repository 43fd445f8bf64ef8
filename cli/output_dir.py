"""Checking a CLI output directory up front, so a bad path is a one-line error before any work."""

from __future__ import annotations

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
