"""Compile the simulator's numba kernels into their disk cache once, at install, instead of in a user's first call.

The kernels (`kernels.py`, `streamlines.py`) are `cache=True`: compiled on first use, then loaded from
`sim/__pycache__` by every later process. On a fresh machine the first `smoke-video generate` would compile the
physics guide's kernels itself: 38 s instead of 10 on the 2-core VM. `make install` runs this module, which calls
each kernel once at a tiny size with the argument types the project uses (float32 fields, the physics guide, a
scene's simulation, the streamline tracer), so their compiled code is on disk before anyone waits for it.

Run: python -m smoke_video.sim.compile_kernels
"""

from __future__ import annotations

import time

import numpy as np

from smoke_video.sim import kernels, streamlines
from smoke_video.sim.params import SimParams
from smoke_video.sim.simulate import simulate
from smoke_video.sim.video_guide import physics_guide_frames


def cached_kernels() -> dict[str, object]:
    """Every disk-cached numba kernel of the simulator, by name."""
    found = {}
    for module in (kernels, streamlines):
        for name, value in vars(module).items():
            options = getattr(value, "targetoptions", None)
            if options is not None and getattr(value, "_cache", None) is not None and hasattr(value, "signatures"):
                if type(value._cache).__name__ != "NullCache":
                    found[f"{module.__name__.rsplit('.', 1)[-1]}.{name}"] = value
    return found


def compile_kernels() -> list[str]:
    """Call every path that runs a cached kernel once, at 16 x 16; returns the kernels called directly (a kernel
    only called from another one is compiled into it and may get no signature of its own)."""
    size = 16
    y, x = np.mgrid[0:size, 0:size].astype(np.float32) / size
    psi = (np.sin(np.pi * x) * np.sin(np.pi * y)).astype(np.float32)
    frame = np.full((size, size, 3), 0.1, np.float32)
    frame[6:10, 6:10] = 0.8
    physics_guide_frames(frame, psi, num_frames=2)  # the video stage's guide: advection, forces, projection
    params = SimParams(height=size, width=size, warmup_steps=1)
    for _ in simulate(params, np.random.default_rng(0), n_frames=2):  # the dataset's scenes (vorticity, sources)
        pass
    u, v = np.gradient(psi)
    streamlines.trace_streamlines(u.astype(np.float32), -v.astype(np.float32), k=4)  # the sketches
    return sorted(name for name, kernel in cached_kernels().items() if kernel.signatures)


def main() -> None:
    start = time.perf_counter()
    done = compile_kernels()
    print(f"numba kernels compiled into their disk cache: {len(done)} in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
