"""`smoke-video studio`: the default-pipeline lookup, serving at the printed URL, and one-line errors."""

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import types
import urllib.request

import pytest

from smoke_video.cli.studio import RANDOM_FALLBACK, default_pipeline


def fake_pretrained(monkeypatch, default_pipeline_path):
    module = types.ModuleType("smoke_video.pretrained")
    module.default_pipeline_path = default_pipeline_path
    monkeypatch.setitem(sys.modules, "smoke_video.pretrained", module)


def test_default_is_the_bundled_pipeline_when_there_is_one(monkeypatch, tmp_path):
    fake_pretrained(monkeypatch, lambda: tmp_path / "pipe")
    assert default_pipeline() == (str(tmp_path / "pipe"), None)


@pytest.mark.parametrize("case", ["no module", "no folder", "lookup fails"])
def test_without_a_bundled_pipeline_random_tiny_with_a_warning(monkeypatch, case):
    if case == "no module":
        monkeypatch.setitem(sys.modules, "smoke_video.pretrained", None)  # import raises ImportError
    elif case == "no folder":
        fake_pretrained(monkeypatch, lambda: None)
    else:

        def missing():
            raise FileNotFoundError("weights not downloaded")

        fake_pretrained(monkeypatch, missing)
    spec, warning = default_pipeline()
    assert spec == RANDOM_FALLBACK and "random weights" in warning
    if case == "lookup fails":
        assert "weights not downloaded" in warning


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_until(proc: subprocess.Popen, marker: str, timeout: float) -> str:
    """stdout of `proc` up to the first line containing `marker` (fails on exit or timeout)."""
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    text, deadline = "", time.monotonic() + timeout
    while marker not in text:
        if time.monotonic() > deadline or (proc.poll() is not None and lines.empty()):
            pytest.fail(f"studio: expected {marker!r} on stdout, got {text!r} (exit code {proc.poll()})")
        try:
            text += lines.get(timeout=1.0)
        except queue.Empty:
            continue
    return text


def test_studio_serves_at_the_printed_url(tmp_path):
    port = free_port()
    argv = [sys.executable, "-m", "smoke_video.cli.main", "studio", "--pipeline=tiny", f"--port={port}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([*argv, f"--out={tmp_path}"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        printed = read_until(proc, "smoke-video studio: http", timeout=600)  # a loaded machine: minutes
        assert "random weights" in printed  # a preset is never passed off as a trained model
        url = printed.split("smoke-video studio: ")[1].split()[0]
        assert url == f"http://127.0.0.1:{port}/"
        with urllib.request.urlopen(url, timeout=30) as response:
            assert response.status == 200 and "smoke-video studio" in response.read().decode()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) in (0, 130)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--port=0"], "--port"),
        (["--port=70000"], "--port"),
        (["--host="], "--host"),
        (["--pipeline=nope"], "--pipeline"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, run_cli, extra, flag):
    code, err = run_cli(["studio", f"--out={tmp_path}", *extra])
    assert code == 2 and err.count("\n") == 1 and flag in err and "Traceback" not in err


def test_a_busy_port_is_one_line(tmp_path, run_cli):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        code, err = run_cli(["studio", "--pipeline=tiny", f"--port={busy.getsockname()[1]}", f"--out={tmp_path}"])
    assert code == 2 and err.count("\n") == 1 and "--port" in err
