"""Entry point of the `smoke-video` command.

Each subcommand lives in its own module under `smoke_video.cli` and exposes `COMMAND`, `HELP` and `DESCRIPTION`
(its name and texts; `PARSER_OPTIONS`: other `add_parser` keywords), `add_arguments(parser)` and `run(args)`;
`build_parser` registers them all alike.
Heavy imports (torch, diffusers) happen inside the subcommand's `run`, so `--help` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import warnings
from collections.abc import Sequence

from smoke_video import __version__
from smoke_video.atomic import describe_os_error
from smoke_video.cli.deferred_inits import defer_package_inits
from smoke_video.cli.errors import CLIError
from smoke_video.cli.fast_exit import exit_now


# Module names under smoke_video.cli, in the order `--help` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = ("simulate", "build_dataset", "generate", "eval", "train", "reproduce", "studio")


def _one_line_warning(prefix: str):
    """A `warnings.showwarning` that prints "PREFIX: warning: message" (no source line)."""

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"{prefix}: warning: {' '.join(str(message).split())}", file=file or sys.stderr)

    return show


_TYPE_WORDS = {"int": "an integer", "float": "a number", "str": "a string"}


def argparse_message(message: str) -> str:
    """argparse's wording in ours, "name: expected X, got Y" (e.g. for "argument --size: invalid int value: 'ten'")."""
    if m := re.fullmatch(r"argument (\S+): invalid (\w+) value: (.*)", message):
        return f"{m[1]}: expected {_TYPE_WORDS.get(m[2], m[2])}, got {m[3]}"
    if m := re.fullmatch(r"argument (\S+): invalid choice: (.*?) \(choose from (.*)\)", message):
        return f"{m[1]}: expected one of {m[3]}, got {m[2]}"
    if m := re.fullmatch(r"the following arguments are required: (.*)", message):
        return f"{m[1]}: expected a value, got none (required)"
    if m := re.fullmatch(r"unrecognized arguments: (.*)", message):
        return f"expected only the options in --help, got unrecognized: {m[1]}"
    return message


class _Parser(argparse.ArgumentParser):
    """argparse parser whose errors are one line naming the argument (exit code 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {' '.join(argparse_message(message).split())}\n")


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
        options = getattr(module, "PARSER_OPTIONS", {})  # other `add_parser` keywords (eval: its epilog)
        command = subparsers.add_parser(module.COMMAND, help=module.HELP, description=module.DESCRIPTION, **options)
        module.add_arguments(command)
        command.set_defaults(func=module.run)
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


def entry() -> None:
    """The `smoke-video` console script: `main()`, then the process ends without the interpreter's teardown
    (`fast_exit.py`: 1.3–2.0 s of a `generate` on 2 cores); the few package `__init__`s of diffusers and
    transformers that import everything run only if something asks for them (`deferred_inits.py`)."""
    defer_package_inits()
    exit_now(main())


if __name__ == "__main__":
    entry()
