"""Faults survived: a full disk, a failing encoder, a read-only --out, a TorchScript file that is code.

Disk full is tested two ways: a tiny tmpfs mounted for the test (where the machine allows mounting; skipped
elsewhere) and a patched writer that raises ENOSPC (everywhere). Either way: exit code 2, one line naming the
file and "No space left on device", and no partial output published.
"""

import errno
import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch

from smoke_video.atomic import atomic_paths
from smoke_video.cli.main import main


def _tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def _errors(err: str) -> list[str]:
    """The command's own stderr lines (progress bars, which redraw with carriage returns, left out)."""
    lines = [part.strip() for line in err.splitlines() for part in line.split("\r")]
    assert "Traceback" not in err, err
    return [line for line in lines if line.startswith("smoke-video")]


def _visible(path: Path) -> list[str]:
    """Published files (hidden temporaries excluded) under path."""
    return sorted(str(p.relative_to(path)) for p in path.rglob("*") if p.is_file() and not p.name.startswith("."))


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 KiB tmpfs (root and mount(8) needed; otherwise the test is skipped)."""
    mount = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()[:80]})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def _fill(disk: Path, leave: int) -> None:
    """Fill the disk until about `leave` bytes are free."""
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    if free > leave:
        (disk / ".ballast").write_bytes(b"\0" * (free - leave))


def test_atomic_paths_publish_all_or_nothing(tmp_path):
    targets = [tmp_path / "a.txt", tmp_path / "b.txt"]
    targets[0].write_text("old")
    with pytest.raises(OSError):
        with atomic_paths(targets) as (a, b):
            a.write_text("new")
            raise OSError(errno.ENOSPC, "No space left on device", str(b))
    assert targets[0].read_text() == "old" and not targets[1].exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no temporaries left
    with atomic_paths(targets) as (a, b):
        a.write_text("A")
        b.write_text("B")
    assert [t.read_text() for t in targets] == ["A", "B"]


def test_ffmpeg_failure_publishes_no_video(tmp_path, monkeypatch):
    """A failing encoder (here: an ffmpeg that exits 1 after writing nothing) is an OSError, not a 0-byte mp4."""
    from smoke_video import video_file

    fake = tmp_path / "ffmpeg"
    fake.write_text(
        "#!/bin/sh\ncat > /dev/null\necho 'av_interleaved_write_frame(): No space left on device' >&2\nexit 1\n"
    )
    fake.chmod(0o755)
    monkeypatch.setattr(video_file, "ffmpeg_exe", lambda: str(fake))
    with pytest.raises(OSError) as info:
        video_file.write_mp4(tmp_path / "out" / "v.mp4", np.zeros((3, 8, 8, 3), np.uint8), 8)
    assert info.value.errno == errno.ENOSPC and "v.mp4" in str(info.value.filename)
    assert list((tmp_path / "out").iterdir()) == []
    fake.write_text("#!/bin/sh\ncat > /dev/null\nexit 0\n")  # "succeeds" but writes nothing
    with pytest.raises(OSError, match="ffmpeg failed"):
        video_file.write_mp4(tmp_path / "out" / "v.mp4", np.zeros((3, 8, 8, 3), np.uint8), 8)
    assert list((tmp_path / "out").iterdir()) == []


def test_simulate_on_a_full_disk_is_one_line_and_publishes_nothing(tiny_disk, run_cli):
    _fill(tiny_disk, 12 * 1024)
    code, err = run_cli(["simulate", "--size=32", "--frames=8", "--quiet", f"--out={tiny_disk / 'sim'}"])
    assert code == 2 and len(_errors(err)) == 1, err
    assert "No space left on device" in err
    assert _visible(tiny_disk / "sim") == []  # in particular no 0-byte preview.mp4


def test_build_dataset_on_a_full_disk_is_one_line_and_resumes(tiny_disk, tmp_path, run_cli):
    flags = ["--size=16", "--n-scenes=2", "--n-frames=10", "--clip-start=2", "--clip-end=8", "--sample-frames=3"]
    flags += ["--pairs-per-scene=2", "--quiet"]
    _fill(tiny_disk, 8 * 1024)
    out = tiny_disk / "data"
    code, err = run_cli(["build-dataset", f"--out={out}", *flags])
    assert code == 2 and len(_errors(err)) == 1, err
    assert "No space left on device" in err
    assert not list(out.glob("scenes/*/scene.json"))  # no scene marked complete
    (tiny_disk / ".ballast").unlink()
    assert main(["build-dataset", f"--out={out}", *flags]) == 0  # the same command finishes it
    reference = tmp_path / "ref"
    assert main(["build-dataset", f"--out={reference}", *flags]) == 0
    assert _tree(out) == _tree(reference)


@pytest.fixture(scope="module")
def sketch_file(tmp_path_factory) -> Path:
    import cv2

    folder = tmp_path_factory.mktemp("sketch")
    image = np.full((48, 64), 255, np.uint8)
    cv2.polylines(image, [np.array([[4, 42], [21, 8], [42, 24], [60, 6]], np.int32)], False, 0, 2, cv2.LINE_AA)
    cv2.imwrite(str(folder / "sketch.png"), image)
    return folder / "sketch.png"


GEN = ["--prompt=white smoke", "--steps=1", "--num-frames=2", "--pipeline=tiny"]


def test_generate_on_a_full_disk_is_one_line_and_publishes_nothing(tiny_disk, sketch_file, run_cli):
    _fill(tiny_disk, 6 * 1024)
    code, err = run_cli(["generate", f"--sketch={sketch_file}", *GEN, f"--out={tiny_disk / 'gen'}"])
    assert code == 2 and len(_errors(err)) == 1, err
    assert "No space left on device" in err
    assert _visible(tiny_disk / "gen") == []


@pytest.mark.parametrize("failing", ["video.mp4", "psi.npy", "generate.json"])
def test_generate_with_a_writer_raising_enospc_publishes_none_of_its_files(
    failing, sketch_file, tmp_path, monkeypatch, run_cli
):
    """Whichever file hits the full disk, none of the six is published (they go out together)."""
    from smoke_video.video_file import VideoWriteError

    real_write_bytes = Path.write_bytes

    def write_bytes(self, data):
        if self.name.startswith(f".{failing}."):
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real_write_bytes(self, data)

    monkeypatch.setattr(Path, "write_bytes", write_bytes)
    if failing == "video.mp4":
        from smoke_video import video_file

        def encode(tmp, frames, fps, target=None):
            raise VideoWriteError(errno.ENOSPC, "ffmpeg failed: No space left on device", str(target))

        monkeypatch.setattr(video_file, "encode_mp4", encode)
    out = tmp_path / "gen"
    code, err = run_cli(["generate", f"--sketch={sketch_file}", *GEN, f"--out={out}"])
    assert code == 2 and len(_errors(err)) == 1 and "No space left on device" in err, err
    assert f"{out / failing}: No space left on device" in _errors(err)[0]  # the file the user asked for
    assert _visible(out) == [] and list(out.iterdir()) == []  # no temporaries either


def test_eval_checks_out_before_any_compute(tmp_path, monkeypatch, run_cli):
    """A file as --out, or a folder under a file, fails at once: the evaluation never starts."""
    from smoke_video.eval import evaluate

    def fail(*args, **kwargs):
        raise AssertionError("evaluate ran before --out was checked")

    monkeypatch.setattr(evaluate, "evaluate", fail)
    (tmp_path / "ref").mkdir()
    (tmp_path / "pred").mkdir()
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        argv = ["eval", f"--ref={tmp_path / 'ref'}", f"--pred=a={tmp_path / 'pred'}", f"--out={out}", "--no-progress"]
        code, err = run_cli([*argv, "--metrics=psnr"])
        assert code == 2 and "--out" in err and len(_errors(err)) == 1, err


class _WritingDetector(torch.nn.Module):
    """A "detector" that leaves a trace when its code runs (TorchScript can call torch.save)."""

    def __init__(self, marker: str) -> None:
        super().__init__()
        self.marker = marker

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        torch.save(torch.zeros(1), self.marker)
        return x.mean(dim=(2, 3, 4))


def _videos(folder: Path, n: int = 2) -> None:
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        np.savez(folder / f"v{i}.npz", video=rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_detector_runs_only_with_the_opt_in_naming_it(tmp_path, monkeypatch, run_cli):
    marker = tmp_path / "ran.txt"
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    try:
        torch.jit.script(_WritingDetector(str(marker))).save(str(hub / "i3d_torchscript.pt"))
    except Exception as err:  # pragma: no cover - a torch without torch.save in TorchScript
        pytest.skip(f"cannot script a writing detector here: {err}")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.delenv("SMOKE_VIDEO_I3D_WEIGHTS", raising=False)
    _videos(tmp_path / "ref")
    _videos(tmp_path / "pred")
    argv = ["eval", f"--ref={tmp_path / 'ref'}", f"--pred=a={tmp_path / 'pred'}", "--metrics=fvd"]
    argv += ["--fvd-resolution=32", "--fvd-bootstrap=0", "--no-progress", "--no-cache"]
    # found in the hub cache: refused, never loaded or run
    code, err = run_cli([*argv, f"--out={tmp_path / 'out1'}"])
    assert code == 2 and "--i3d-torchscript" in err and "executable code" in err, err
    assert not marker.exists() and not (tmp_path / "out1").exists()
    # named explicitly as weights: refused too
    code, err = run_cli([*argv, f"--i3d-weights={hub / 'i3d_torchscript.pt'}", f"--out={tmp_path / 'out2'}"])
    assert code == 2 and "--i3d-torchscript" in err and not marker.exists()
    # the opt-in naming the file: it runs, and the output says which file it was
    assert main([*argv, f"--i3d-torchscript={hub / 'i3d_torchscript.pt'}", f"--out={tmp_path / 'out3'}"]) == 0
    assert marker.exists()
    summary = json.loads((tmp_path / "out3" / "summary.json").read_text())
    (label,) = [k for k in summary["weights"] if k.startswith("FVD")]
    assert "--i3d-torchscript" in summary["weights"][label][0]


def test_state_dicts_in_the_hub_cache_come_before_torchscript(tmp_path, monkeypatch):
    from smoke_video.eval.weights import I3D_SPEC, resolve_weights

    hub = tmp_path / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    (hub / "i3d_torchscript.pt").write_bytes(b"x")
    (hub / "i3d_pretrained_400.pt").write_bytes(b"x")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    monkeypatch.delenv("SMOKE_VIDEO_I3D_WEIGHTS", raising=False)
    assert resolve_weights(I3D_SPEC).path.name == "i3d_pretrained_400.pt"


def test_cli_warnings_are_one_line(sketch_file, tmp_path, capsys):
    """A 10,000-character prompt is cut to the text encoder's 77 tokens - and the CLI says so, in one line."""
    prompt = "white smoke " * 900
    argv = [
        "generate",
        f"--sketch={sketch_file}",
        f"--prompt={prompt}",
        "--steps=1",
        "--num-frames=2",
        "--pipeline=tiny",
    ]
    assert main([*argv, f"--out={tmp_path / 'gen'}"]) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if "warning:" in line]
    assert any("prompt: expected at most 77 tokens" in line and "cut:" in line for line in warnings), err
    assert all(line.startswith("smoke-video generate: warning: ") for line in warnings)
    assert "kept in float32" not in err  # diffusers' empty-list warning is silenced at our build


def test_python_api_warns_for_truncated_prompts():
    from smoke_video.pipelines.components import build_stage_components
    from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
    from smoke_video.text import PromptTruncatedWarning

    pipe = MotionControlVideoPipeline(**build_stage_components("video", "tiny"))
    with pytest.warns(PromptTruncatedWarning, match="cut: 'smoke smoke"):
        pipe.encode_prompt(["white " + "smoke " * 100], torch.device("cpu"), False)
    with pytest.warns(PromptTruncatedWarning, match="negative_prompt"):
        pipe.encode_prompt(["white"], torch.device("cpu"), True, negative_prompt="dark " * 100)


def test_builds_print_no_empty_fp32_warning():
    code = (
        "from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline; "
        "SmokeVideoPipeline.from_preset('tiny')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "kept in float32" not in out.stdout + out.stderr
