"""What a run will cost before it starts: memory and time estimates, and refusals that state them.

A request that cannot fit in memory or cannot finish is refused at the boundary with the estimate
(`BudgetError`, a ValueError), instead of hanging, being killed by the OOM killer, or running for days.
The estimates are deliberately simple (stated in each function) and err on the low side: a refusal
means the run would certainly not fit, not that it might.
"""

from __future__ import annotations

import os


# Simulator speed, from BENCHMARKS.md ("Simulator"): about 17-21 ms of CPU per step at 384^2 with ~2 CFL
# substeps, i.e. ~1.2e-7 s per cell and step, and ~0.3 ms of fixed cost per step on small grids.
SECONDS_PER_CELL_STEP = 1.0e-7
SECONDS_PER_STEP = 2.0e-4
MAX_SECONDS = 30 * 24 * 3600.0  # a single command that would run longer than a month is refused


class BudgetError(ValueError):
    """A request whose estimated memory or time is out of reach; `field` names the argument to change."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def available_memory() -> int:
    """Bytes of memory available to a new allocation now (Linux MemAvailable; else physical memory)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (OSError, ValueError, AttributeError):
        return 1 << 62  # unknown: never refuse on memory


def format_bytes(n: float) -> str:
    """1.5 GiB, 320 MiB, ..."""
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def format_seconds(s: float) -> str:
    """3.2 days, 5.0 h, 12 min, 40 s."""
    for unit, size in (("years", 365 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            return f"{s / size:.1f} {unit}"
    return f"{s:.0f} s"


def simulation_seconds(height: int, width: int, steps: int) -> float:
    """CPU seconds of `steps` simulator steps on a height x width grid (one core, see the constants)."""
    return steps * (SECONDS_PER_STEP + height * width * SECONDS_PER_CELL_STEP)


def check_memory(field: str, needed: float, what: str, available: int | None = None) -> None:
    """Refuse (BudgetError naming `field`) when `needed` bytes exceed the memory available now."""
    available = available_memory() if available is None else available
    if needed > available:
        raise BudgetError(
            field,
            f"expected a request that fits in memory, got one needing about {format_bytes(needed)} ({what}) "
            f"with {format_bytes(available)} available",
        )


def check_simulation(field: str, height: int, width: int, steps: int, what: str) -> float:
    """Refuse a simulation estimated to run longer than MAX_SECONDS; returns the estimate in seconds."""
    seconds = simulation_seconds(height, width, steps)
    if seconds > MAX_SECONDS:
        raise BudgetError(
            field,
            f"expected a run that can finish (at most {format_seconds(MAX_SECONDS)}), got {what}: "
            f"{steps:,} solver steps at {height}x{width}, about {format_seconds(seconds)} of CPU time",
        )
    return seconds


def full_resolution_bytes(images: int, channels: int, height: int, width: int, live: int = 4) -> float:
    """Bytes of `live` float32 activations (images, channels, height, width): a VAE layer at full resolution
    holds its input, output, a normalisation temporary and a residual at once."""
    return float(live) * images * channels * height * width * 4
