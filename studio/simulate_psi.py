""" "Simulate from ψ": a generated ψ drives the guided smoke simulation (`smoke-video simulate --guide-psi`).

The simulation is the CLI command itself (Dissertation eq. 5.11-5.12), run as a child process into
RUN/simulated/ (the studio sits beside the CLI, not on it); its smoke panel alone is written as
RUN/simulated/smoke.mp4, to play beside the generated video.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from smoke_video.studio.errors import StudioInputError
from smoke_video.video_file import write_mp4


def simulate_from_psi(
    psi_path: str | Path,
    out_dir: str | Path,
    size: int = 64,
    frames: int = 48,
    seed: int = 0,
    guide_c: float = 1.0,
    fps: int = 24,
    timeout: float = 3600.0,
) -> list[Path]:
    """Run `simulate --guide-psi psi_path` into `out_dir`; [smoke.mp4, preview.mp4, fields.npz, scene.json].

    Bad settings or a failed simulation raise StudioInputError with the command's one-line message.
    """
    out_dir = Path(out_dir)
    if not Path(psi_path).is_file():
        raise StudioInputError("Simulate from ψ: generate first (there is no ψ yet)")
    argv = [
        sys.executable,
        "-m",
        "smoke_video.cli.main",
        "simulate",
        f"--guide-psi={psi_path}",
        f"--size={size}",
        f"--frames={frames}",
        f"--seed={seed}",
        f"--guide-c={guide_c}",
        f"--fps={fps}",
        f"--out={out_dir}",
        "--quiet",
    ]
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise StudioInputError(f"Simulate from ψ: no result after {timeout:.0f} s") from None
    if done.returncode != 0:
        lines = [line for line in done.stderr.strip().splitlines() if line.strip()]
        message = lines[-1] if lines else f"exit code {done.returncode}"
        raise StudioInputError(f"Simulate from ψ: {message.removeprefix('smoke-video simulate: error: ')}")
    with np.load(out_dir / "fields.npz") as fields:
        rgb = fields["rgb"]  # (F, H, W, 3) uint8: the smoke alone
    write_mp4(out_dir / "smoke.mp4", rgb, fps)
    return [out_dir / name for name in ("smoke.mp4", "preview.mp4", "fields.npz", "scene.json")]
