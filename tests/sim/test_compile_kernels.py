"""sim/compile_kernels.py: `make install` compiles every disk-cached numba kernel of the simulator."""

import os
import subprocess
import sys
from pathlib import Path

from smoke_video.sim.compile_kernels import cached_kernels


def test_every_cached_kernel_lands_in_a_fresh_disk_cache(tmp_path):
    """What `make install` runs, in a process with an empty cache: an index for every cached kernel is written."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "smoke_video.sim.compile_kernels"], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "numba kernels compiled into their disk cache" in done.stdout
    indexed = {path.name.split("-")[0] for path in Path(tmp_path).rglob("*.nbi")}
    kernels = set(cached_kernels())
    assert {"kernels._maccormack", "kernels._apply_forces", "kernels._divergence", "streamlines._trace_all"} <= kernels
    assert indexed == kernels  # a new cached kernel the install step does not reach fails here
