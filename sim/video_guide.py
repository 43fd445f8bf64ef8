"""The physics guide of the video stage: the first frame's smoke moved by our simulator under ψ guidance and buoyancy.

The steady warp (`smoke_video.psi_advection`) carries the first frame along one ψ for every frame: nothing
accelerates, nothing rises, the smoke moves at a fraction of the truth's speed. Here the first frame's smoke is
simulated instead (Dissertation Ch. 5-6 guided simulation; the idea of Fluid Composer): the velocity starts as ψ's
(`guide.guide_from_psi_image`, exactly divergence-free on the MAC grid), the guiding force
f = c / dt (V_G - V) keeps it near ψ's flow (eq. 5.11-5.12, `GuideField`), buoyancy lifts the smoke where it is
dense, and the projection keeps every step incompressible.

What is simulated comes back from the frame itself, with no look or prompt needed: the background is a vertical
gradient fitted to the pixels farthest from being smoke (`estimate_background`; every render of ours is one, and
generated frames follow them), the smoke's colour excess E = rgb - background (3 channels) is carried as passive
scalars with the simulator's own MacCormack advection, substep by substep with the velocity that moves the density,
and the density that buoyancy acts on is |E| (RGB distance from the background, in [0, sqrt 3]). Frame f is
background + E after f x `steps_per_frame` steps. For a render of ours E = alpha (c - bg), so moving E moves the
smoke's opacity exactly as the renderer would draw it; the thickness law (Beer-Lambert) is not inverted, which
only changes how strongly buoyancy acts on thin and thick smoke.

The truth's sources keep emitting while its smoke decays (`sim/scene.py`: lifetime 60-120 steps), so plumes grow
stems. The guide estimates the source from the frame: decaying smoke is densest where it is freshest, so the
source is where |E| is at least `source_threshold` of its maximum; there E relaxes back towards its first-frame
value at rate `emission` per unit time, and everywhere E decays at rate `decay` (about the data's mean lifetime).

All arrays are image layout (row 0 = top), float32, RGB in [0, 1]; the simulator works y-up internally.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from smoke_video.sim.guide import guide_from_psi_image
from smoke_video.sim.kernels import advect_maccormack_fast
from smoke_video.sim.params import SimParams
from smoke_video.sim.state import SmokeState
from smoke_video.sim.step import SceneFields, substep, substeps


BACKGROUND_FRACTION = 0.5  # the fraction of pixels nearest the first background fit that the final fit uses


@dataclass(frozen=True)
class PhysicsGuideSettings:
    """How the guide simulates: recorded in the video U-Net's config (`physics_guide`), so training and sampling agree.

    steps_per_frame: simulator steps (dt = 1, the dataset's unit) per video frame = the dataset's sample stride x its
        steps per stored frame (4 for the `cpu` data: 16 frames every 4th stored frame, one step per stored frame).
    guidance: c of eq. 5.12 (0: the flow evolves freely from ψ's; 1: pinned to ψ's flow each step).
    buoyancy: upward acceleration per unit of |E| (the smoke's RGB distance from the background).
    vorticity_eps: vorticity confinement (0 = off).
    emission: rate per unit time at which E inside the estimated source relaxes to its first-frame value (0: none).
    source_threshold: the source is where |E| >= this fraction of the first frame's maximum |E|.
    decay: E's decay rate per unit time (1 / the smoke's lifetime; 0: the smoke never fades).

    The defaults were chosen on the cpu dataset's validation windows (`benchmarks/bench_video_stage.py` measures
    the guide on the test windows).
    """

    steps_per_frame: int = 4
    guidance: float = 0.1
    buoyancy: float = 0.08
    vorticity_eps: float = 0.0
    emission: float = 0.3
    source_threshold: float = 0.4
    decay: float = 0.01

    def __post_init__(self) -> None:
        if isinstance(self.steps_per_frame, bool) or not isinstance(self.steps_per_frame, int):
            raise ValueError(f"physics guide steps_per_frame: expected an integer, got {self.steps_per_frame!r}")
        if not 1 <= self.steps_per_frame <= 64:
            raise ValueError(
                f"physics guide steps_per_frame: expected an integer in [1, 64], got {self.steps_per_frame}"
            )
        ranges = (
            ("guidance", 0.0, 1.0),
            ("buoyancy", -1.0, 1.0),
            ("vorticity_eps", 0.0, 1.0),
            ("emission", 0.0, 1.0),
            ("source_threshold", 0.0, 1.0),
            ("decay", 0.0, 1.0),
        )
        for name, low, high in ranges:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"physics guide {name}: expected a finite number, got {value!r}")
            if not low <= value <= high:
                raise ValueError(f"physics guide {name}: expected a number in [{low}, {high}], got {value!r}")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PhysicsGuideSettings:
        """Settings from a config dict (e.g. the U-Net's `physics_guide`); unknown keys are an error."""
        if not isinstance(values, dict):
            raise ValueError(f"physics_guide: expected a dict of settings, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"physics_guide: expected keys from {sorted(known)}, got unknown {unknown}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def estimate_background(rgb: np.ndarray) -> np.ndarray:
    """The background (H, W, 3) of a frame (H, W, 3) in [0, 1]: a vertical linear gradient, like the renderer's.

    A first fit through each row's median colour, then a second through the mean colour, per row, of the half of
    the pixels nearest the first fit (smoke is what differs from the background, and it covers less than half of a
    frame in every scene we render).
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or min(rgb.shape[:2]) < 2:
        raise ValueError(f"estimate_background: expected an RGB frame (H >= 2, W >= 2, 3), got {rgb.shape}")
    height = rgb.shape[0]
    t = np.linspace(0.0, 1.0, height, dtype=np.float64)
    design = np.stack([1.0 - t, t], axis=1)  # (H, 2): top and bottom colour weights per row

    def fit(row_colours: np.ndarray, weights: np.ndarray) -> np.ndarray:
        w = np.sqrt(weights)[:, None]
        ends, *_ = np.linalg.lstsq(design * w, row_colours * w, rcond=None)  # (2, 3): top, bottom
        return (design @ ends).astype(np.float32)  # (H, 3)

    first = fit(np.median(rgb, axis=1).astype(np.float64), np.ones(height))
    distance = np.linalg.norm(rgb - first[:, None, :], axis=-1)  # (H, W)
    near = distance <= np.quantile(distance, BACKGROUND_FRACTION)
    counts = near.sum(axis=1)
    means = np.where(counts[:, None] > 0, (rgb * near[..., None]).sum(axis=1) / np.maximum(counts, 1)[:, None], 0.0)
    background = fit(means.astype(np.float64), counts.astype(np.float64) + 1e-6)
    return np.broadcast_to(np.clip(background, 0.0, 1.0)[:, None, :], rgb.shape).copy()


def background_distance(rgb: np.ndarray) -> np.ndarray:
    """(H, W): each pixel's RGB distance from the frame's fitted background (`estimate_background`): its smoke."""
    rgb = np.asarray(rgb, dtype=np.float32)
    return np.linalg.norm(rgb - estimate_background(rgb), axis=-1)


def guide_sim_params(height: int, width: int, settings: PhysicsGuideSettings) -> SimParams:
    """The simulator's parameters for the guide: buoyancy and vorticity confinement only (no jet, noise, sources)."""
    return SimParams(
        height=height,
        width=width,
        buoyancy=float(settings.buoyancy),
        wind_strength=0.0,
        wind_density_weight=0.0,
        noise_strength=0.0,
        vorticity_eps=float(settings.vorticity_eps),
        velocity_damping=0.0,
        density_dissipation=0.0,
        conserve_mass=False,
        sources=(),
        n_sources=0,
        warmup_steps=0,
    )


def physics_guide_frames(
    first_frame: np.ndarray, psi: np.ndarray, num_frames: int, settings: PhysicsGuideSettings | None = None
) -> np.ndarray:
    """Frames (F, H, W, 3) in [0, 1] of `first_frame` (H, W, 3) in [0, 1] simulated under the guidance of `psi`.

    `psi` is the physical stream function in image layout (any size with the frame's aspect ratio; resized with its
    values scaled, `guide_from_psi_image`). Frame 0 is `first_frame` itself. A zero ψ with zero buoyancy and decay
    returns the first frame repeated (nothing moves or fades); a ψ whose flow is steady under guidance 1 moves the
    smoke along it.
    """
    settings = PhysicsGuideSettings() if settings is None else settings
    frame = np.asarray(first_frame, dtype=np.float32)
    if frame.ndim != 3 or frame.shape[-1] != 3:
        raise ValueError(f"physics_guide_frames: expected a first frame (H, W, 3), got {frame.shape}")
    if not np.all(np.isfinite(frame)):
        raise ValueError("physics_guide_frames: expected a finite first frame, got NaN or Inf")
    if isinstance(num_frames, bool) or not isinstance(num_frames, int) or num_frames < 1:
        raise ValueError(f"physics_guide_frames: expected num_frames >= 1, got {num_frames!r}")
    height, width = frame.shape[:2]
    guide = guide_from_psi_image(np.asarray(psi, dtype=np.float32), height, width, c=float(settings.guidance))
    params = guide_sim_params(height, width, settings)
    background = estimate_background(frame)
    excess = np.ascontiguousarray((frame - background)[::-1].transpose(2, 0, 1))  # (3, H, W) y-up
    first_excess = excess.copy()
    magnitude = np.linalg.norm(excess, axis=0).astype(np.float32)
    source = (magnitude >= settings.source_threshold * magnitude.max()) & (magnitude > 0)
    emission = (settings.emission * source).astype(np.float32)  # per-cell relaxation rate towards the first frame
    state = SmokeState(u=guide.u.astype(np.float32).copy(), v=guide.v.astype(np.float32).copy(), density=magnitude)
    fields = SceneFields()
    frames = [frame]
    for _ in range(1, num_frames):
        for _ in range(settings.steps_per_frame):
            n = substeps(state, params, params.dt)
            for _ in range(n):
                dt = params.dt / n
                state = substep(state, params, dt, fields, guide)
                excess = np.stack([advect_maccormack_fast(e, state.u, state.v, dt) for e in excess])
                excess *= 1.0 - settings.decay * dt
                excess += dt * emission * (first_excess - excess)
            state = state.replace(density=np.linalg.norm(excess, axis=0).astype(np.float32))
        image = background + excess.transpose(1, 2, 0)[::-1]
        frames.append(np.clip(image, 0.0, 1.0).astype(np.float32))
    return np.stack(frames)
