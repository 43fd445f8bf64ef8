"""`set_torch_threads`: the count holds after the simulator's numba kernels start (a fresh process each)."""

import subprocess
import sys

import pytest

from smoke_video.threads import set_torch_threads


PROGRAM = """
import numpy as np, torch
from smoke_video.sim.kernels import divergence_fast
from smoke_video.threads import set_torch_threads
if {fixed}:
    set_torch_threads(1)
else:
    torch.set_num_threads(1)
torch.ones(256, 256).sum()  # torch's OpenMP pool in use before the first kernel, as in training
divergence_fast(np.zeros((16, 17)), np.zeros((17, 16)))  # a parallel kernel: numba's layer starts
print(torch.get_num_threads())
"""


def _threads_after_a_kernel(fixed: bool) -> int:
    env_free = {"PATH": "/usr/bin:/bin", "HF_HUB_OFFLINE": "1", "NUMBA_NUM_THREADS": "2"}
    out = subprocess.run(
        [sys.executable, "-c", PROGRAM.format(fixed=fixed)], env=env_free, check=True, capture_output=True, text=True
    )
    return int(out.stdout.strip().splitlines()[-1])


def test_one_torch_thread_holds_after_the_simulator_starts_its_threads():
    assert _threads_after_a_kernel(fixed=False) == 2  # the trap: numba's layer undid torch.set_num_threads(1)
    assert _threads_after_a_kernel(fixed=True) == 1


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_thread_count_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="threads: expected an integer >= 1, got"):
        set_torch_threads(bad)
