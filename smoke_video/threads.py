"""One thread count per process for torch, held when the simulator's numba kernels start.

numba's OpenMP threading layer, when it starts (the first parallel kernel of a process: the physics guide, the
dataset's simulator), sets OpenMP's thread count to `NUMBA_NUM_THREADS` (every core). torch shares that OpenMP
runtime, so a `torch.set_num_threads(1)` made before is silently undone: two "one thread" training processes on two
cores then run four spinning threads and each step takes several times as long. `set_torch_threads` starts numba's
layer first, then sets torch's count, which then holds.
"""

from __future__ import annotations

import numba
import torch


def set_torch_threads(threads: int) -> None:
    """`torch.set_num_threads(threads)` that numba's threading layer does not undo later."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads: expected an integer >= 1, got {threads!r}")
    numba.get_num_threads()  # starts numba's threading layer now, so its OpenMP setting comes before ours
    torch.set_num_threads(threads)
