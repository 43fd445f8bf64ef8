"""Entry point of the `smoke-video` command.

Each subcommand lives in its own module under `smoke_video.cli` and exposes
`add_parser(subparsers) -> argparse.ArgumentParser` (which sets `func` via `set_defaults`).
Heavy imports (torch, diffusers) happen inside the subcommand's `run`, so `--help` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings
from collections.abc import Sequence

from smoke_video import __version__
from smoke_video.atomic import describe_os_error
from smoke_video.cli.errors import CLIError


# Module names under smoke_video.cli, in the order `--help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = ("simulate", "build_dataset", "generate", "eval", "train", "reproduce", "studio")


def _one_line_warning(prefix: str):
    """A `warnings.showwarning` that prints "PREFIX: warning: message" (no source line)."""

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"{prefix}: warning: {' '.join(str(message).split())}", file=file or sys.stderr)

    return show


class _Parser(argparse.ArgumentParser):
    """argparse parser whose errors are one line naming the argument (exit code 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="smoke-video", description="Sketch-guided smoke video generation.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(f"smoke_video.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"smoke_video.cli.{name}":
                continue  # subcommand not built yet
            raise
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    prefix = f"smoke-video {args.command}"
    with warnings.catch_warnings():
        warnings.showwarning = _one_line_warning(prefix)
        try:
            return int(args.func(args) or 0)
        except CLIError as err:
            print(f"{prefix}: error: {' '.join(str(err).split())}", file=sys.stderr)  # one line, always
            return 2
        except OSError as err:  # a read or write fault (full disk, read-only folder, ...): what failed and why
            print(f"{prefix}: error: {describe_os_error(err)}", file=sys.stderr)
            return 2
        except MemoryError:
            print(f"{prefix}: error: out of memory (try a smaller size or fewer frames)", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{prefix}: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":
    sys.exit(main())
