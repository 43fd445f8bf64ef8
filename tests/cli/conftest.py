"""Shared CLI-test helper: run one command in-process and collect its exit code and stderr."""

import pytest

from smoke_video.cli.main import main


@pytest.fixture
def run_cli(capsys):
    """`run_cli(argv) -> (exit code, stderr)`; argparse's own errors (SystemExit) count as exit codes."""

    def run(argv: list[str]) -> tuple[int, str]:
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        return code, capsys.readouterr().err

    return run
