"""cli/fast_exit.py: the console script ends without the interpreter's teardown, yet exits as a normal exit would."""

import subprocess
import sys
from pathlib import Path

from smoke_video.cli import main as cli_main


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_exit_now_flushes_the_streams_runs_the_atexit_handlers_and_keeps_the_status(tmp_path):
    marker = tmp_path / "atexit.txt"
    code = (
        "import atexit, sys\n"
        f"atexit.register(lambda: open({str(marker)!r}, 'w').write('ran'))\n"
        "sys.stdout.write('partial line, no newline')\n"
        "sys.stderr.write('to stderr')\n"
        "from smoke_video.cli.fast_exit import exit_now\n"
        "exit_now(3)\n"
        "print('never')\n"
    )
    done = run_python(code)
    assert done.returncode == 3
    assert done.stdout == "partial line, no newline" and "to stderr" in done.stderr
    assert marker.read_text() == "ran"


def test_the_console_script_is_the_fast_exit_entry_and_keeps_mains_status(tmp_path):
    pyproject = (Path(cli_main.__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert 'smoke-video = "smoke_video.cli.main:entry"' in pyproject.split("[project.scripts]")[1].split("[")[0]
    done = run_python("import sys; sys.argv = ['smoke-video']; from smoke_video.cli.main import entry; entry()")
    assert done.returncode == 2 and "usage: smoke-video" in done.stdout  # no command: help, status 2
    out = tmp_path / "out"
    code = (
        "import sys; from smoke_video.cli.main import entry; "
        f"sys.argv = ['smoke-video', 'generate', '--example', 'swirl', '--out', {str(out)!r}, '--num-frames', '0']; "
        "entry()"
    )
    done = run_python(code)
    assert done.returncode == 2 and "smoke-video generate: error:" in done.stderr  # the one-line error, flushed
