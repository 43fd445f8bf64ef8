"""Simulator configuration: one frozen dataclass that fully determines a scene (with its seed)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


FAMILIES = ("wind", "noise")
PROJECTIONS = ("direct", "cg")
DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class SimParams:
    """Parameters of one 2D smoke scene (Dissertation Alg. 4.1, Sec. 7.1.1).

    Units: lengths in cells (dx = 1), time in steps of the default `dt = 1`, so velocities
    are cells per unit time and forces are accelerations (cells / time^2). Coordinates are
    y-up: x grows rightward from the left wall, y upward from the bottom wall.

    Forcing: every scene has a *jet* (`wind_*`): a Gaussian band of force along direction
    `wind_angle` that crosses the box, plus a density-weighted part. A spatially uniform force
    in a closed box is a pure gradient that the pressure projection removes exactly, so wind
    must vary in space (the band) or act where the smoke is (the density weight) to have any
    effect. Family "wind" uses an oblique jet (Sec. 7.1.1, first subset); family "noise" adds a
    global Perlin-noise force field to an upward jet (second subset).
    """

    height: int = 64  # grid cells in y (rows); rectangular grids allowed
    width: int = 64  # grid cells in x (columns)
    dt: float = 1.0  # time per step (one output frame = `steps_per_frame` steps)
    family: str = "wind"  # forcing family: "wind" (oblique jet) or "noise" (Perlin field + upward jet)
    buoyancy: float = 0.02  # upward acceleration per unit smoke density (f_b = buoyancy * rho * y_hat)
    wind_angle: float = math.pi / 4  # jet direction, radians from +x (counter-clockwise, y-up)
    wind_strength: float = 0.01  # peak jet acceleration on the jet axis
    wind_width: float = 0.25  # jet Gaussian half-width as a fraction of min(height, width)
    wind_offset: float = 0.0  # signed offset of the jet axis from the box centre, fraction of min(height, width)
    wind_density_weight: float = 1.0  # extra jet acceleration per unit density (wind acting where smoke is)
    noise_strength: float = 0.0  # peak acceleration of the Perlin force field (0 = off)
    noise_scale: float = 0.25  # Perlin lattice period as a fraction of min(height, width)
    noise_octaves: int = 2  # Perlin octaves (each halves the period and amplitude)
    noise_seed: int = 0  # seed of the Perlin gradient lattice (the field is a function of the params)
    vorticity_eps: float = 0.1  # vorticity confinement strength eps_vc (eq. 3.13), 0 = off
    velocity_damping: float = 0.0  # linear drag per unit time (u *= 1 - damping*dt); bounds the speed of forced flow
    density_dissipation: float = 0.0  # smoke decay per unit time (rho *= 1 - dissipation*dt after advection), 0 = off
    conserve_mass: bool = True  # rescale density after advection so advection neither gains nor loses mass
    sources: tuple[tuple[float, float, float], ...] | None = None  # discs (x, y, r) in cells, y-up; None = auto
    n_sources: int = 1  # number of discs placed automatically when `sources` is None
    source_radius: float = 0.04  # auto-placed disc radius as a fraction of min(height, width)
    source_max_height: float = 1.0  # auto-placed disc centres lie at y <= this fraction of the height (1 = anywhere)
    source_rate: float = 0.1  # density added per unit time inside a disc (rho += rate * dt)
    warmup_steps: int = 40  # force-field warm-up steps before sources are placed (where |u| is high)
    cfl: float = (
        3.0  # max cells a value may travel per substep (semi-Lagrangian tolerates up to ~5: Bridson 2015, ch. 3)
    )
    max_substeps: int = 8  # cap on CFL substeps per step
    projection: str = "direct"  # pressure solver: "direct" (DCT, box only) or "cg" (PCG, obstacles allowed)
    cg_tol: float = 1e-8  # PCG stop: max |residual| <= cg_tol * max |divergence|
    cg_max_iter: int = 500  # PCG iteration cap
    dtype: str = "float32"  # floating point type of all fields

    def __post_init__(self) -> None:
        for name in ("height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 4:
                raise ValueError(f"SimParams.{name}: expected an integer >= 4, got {value!r}")
        positive = ("dt", "cfl", "wind_width", "noise_scale", "source_radius")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"SimParams.{name}: expected a finite number > 0, got {value!r}")
        finite = ("buoyancy", "wind_angle", "wind_strength", "wind_offset", "wind_density_weight")
        finite += ("noise_strength", "vorticity_eps", "velocity_damping", "source_rate", "density_dissipation")
        for name in finite:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"SimParams.{name}: expected a finite number, got {value!r}")
        if self.velocity_damping < 0 or self.velocity_damping * self.dt >= 1:
            raise ValueError(
                f"SimParams.velocity_damping: expected 0 <= damping*dt < 1, got {self.velocity_damping!r}"
            )
        if self.density_dissipation < 0 or self.density_dissipation * self.dt >= 1:
            raise ValueError(
                f"SimParams.density_dissipation: expected 0 <= dissipation*dt < 1, got {self.density_dissipation!r}"
            )
        if not (isinstance(self.source_max_height, (int, float)) and 0 < self.source_max_height <= 1):
            raise ValueError(
                f"SimParams.source_max_height: expected a number in (0, 1], got {self.source_max_height!r}"
            )
        if not isinstance(self.conserve_mass, bool):
            raise ValueError(f"SimParams.conserve_mass: expected a bool, got {self.conserve_mass!r}")
        for name in ("noise_octaves", "max_substeps", "cg_max_iter", "n_sources"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name == "n_sources" else 1):
                raise ValueError(f"SimParams.{name}: expected a positive integer, got {value!r}")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ValueError(f"SimParams.warmup_steps: expected an integer >= 0, got {self.warmup_steps!r}")
        for name, choices in (("family", FAMILIES), ("projection", PROJECTIONS), ("dtype", DTYPES)):
            if getattr(self, name) not in choices:
                raise ValueError(f"SimParams.{name}: expected one of {choices}, got {getattr(self, name)!r}")
        if not (self.cg_tol > 0):
            raise ValueError(f"SimParams.cg_tol: expected > 0, got {self.cg_tol!r}")
        if self.sources is not None:
            for s in self.sources:
                if len(s) != 3 or not all(math.isfinite(c) for c in s) or s[2] <= 0:
                    raise ValueError(f"SimParams.sources: expected (x, y, r) triples with r > 0, got {s!r}")

    def replace(self, **changes) -> SimParams:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict (sources as nested lists)."""
        d = dataclasses.asdict(self)
        if d["sources"] is not None:
            d["sources"] = [list(s) for s in d["sources"]]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SimParams:
        """Inverse of `to_dict`; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"SimParams.from_dict: unknown fields {unknown}; expected a subset of {sorted(known)}")
        d = dict(d)
        if d.get("sources") is not None:
            d["sources"] = tuple(tuple(float(c) for c in s) for s in d["sources"])
        return cls(**d)
