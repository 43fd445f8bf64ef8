"""Atomic file writes: a file is either absent or complete, never half-written.

`atomic_path` publishes one file; `atomic_paths` publishes several together (a command's outputs:
none is renamed into place unless every one was written). A full disk, a read-only folder or a
failed encoder therefore leaves the previous files (or nothing) behind, never a truncated one.
`describe_os_error` turns such a failure into the one-line reason the CLI prints.
"""

from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path


def _temporary(path: Path, suffix: str | None) -> Path:
    """A new empty hidden file beside `path` with the usual data-file permissions."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=suffix or "".join(path.suffixes) or ".tmp", dir=path.parent
    )
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a data product gets the usual permissions
    return Path(tmp)


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is fsynced and renamed onto `path`.

    The temporary keeps `path`'s suffix (or `suffix`) so that writers that pick a format by
    extension (imageio, numpy, cv2) behave as they would on the final name. On error the
    temporary is removed and `path` is left untouched.
    """
    with atomic_paths([path], suffix) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | os.PathLike], suffix: str | None = None) -> Iterator[list[Path]]:
    """Temporaries for several files; after the block succeeds all are fsynced, then all renamed into place.

    If the block (or an fsync) fails, every temporary is removed and no target changes. The renames
    come last and are each atomic; on one file system they do not fail for lack of space.
    """
    targets = [Path(p) for p in paths]
    temporaries: list[Path] = []
    try:
        for target in targets:
            temporaries.append(_temporary(target, suffix))
        yield list(temporaries)
        for tmp in temporaries:
            _fsync(tmp)
        for tmp, target in zip(temporaries, targets):
            os.replace(tmp, target)
    except OSError as err:  # name the file the user asked for, not our hidden temporary
        names = {os.fspath(tmp): os.fspath(target) for tmp, target in zip(temporaries, targets)}
        if err.filename is not None and os.fspath(err.filename) in names:
            raise type(err)(err.errno, err.strerror, names[os.fspath(err.filename)]) from err
        raise
    finally:
        for tmp in temporaries:
            if tmp.exists():
                tmp.unlink()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def describe_os_error(err: OSError) -> str:
    """One line for a failed read or write: the file and the system's reason ("No space left on device")."""
    reason = err.strerror or str(err) or type(err).__name__
    if err.errno == errno.ENOSPC:
        reason = "No space left on device"
    where = err.filename if err.filename is not None else ""
    text = f"{os.fspath(where)}: {reason}" if where else reason
    return " ".join(text.split())  # one line, whatever the library put in the message
