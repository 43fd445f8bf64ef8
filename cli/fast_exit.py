"""Ending the CLI's process without the interpreter's teardown, once the command has returned.

With torch, diffusers and transformers imported, CPython's finalisation (clearing every module, then the native
libraries' own exit work) takes 1.3–2.0 s on the 2-core VM (`benchmarks/bench_generate.py`, "teardown") — more
than the video stage of a `generate`. By then the command is done: every output is written atomically and closed,
and no command leaves a thread running once it returns. `exit_now` flushes the standard streams, runs the atexit
handlers as a normal exit would (logging's shutdown, the finalizers of temporary folders, the libraries' own), and
ends the process with that status (`os._exit`), skipping only the teardown.
"""

from __future__ import annotations

import atexit
import os
import sys
from typing import NoReturn


def _flush() -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):  # closed or replaced streams: nothing left to flush
            pass


def exit_now(code: int) -> NoReturn:
    """Flush stdout/stderr, run the atexit handlers, then end the process with status `code`."""
    _flush()
    atexit._run_exitfuncs()  # what a normal exit runs first (CPython's own hook for it)
    _flush()
    os._exit(code)
