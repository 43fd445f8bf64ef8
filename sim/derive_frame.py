"""Everything stored per frame, from one simulator state: fields, render, sketch, masked sketch.

One place for the dataset's per-frame recipe, so `build-dataset` and the `simulate` preview
produce the same products from the same state (Dissertation Sec. 7.1.1-7.1.2).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smoke_video.sim.frame import FrameFields, frame_fields
from smoke_video.sim.masked_sketch import dilation_radius, masked_sketch
from smoke_video.sim.render import RenderParams, background_image, composite, smoke_alpha
from smoke_video.sim.state import SmokeState
from smoke_video.sim.streamlines import streamline_sketch


@dataclass(frozen=True)
class DerivedFrame:
    """One frame's products, image layout (row 0 = top)."""

    fields: FrameFields  # density, u, v, psi: float32 (H, W)
    alpha: np.ndarray  # (H, W) float32 smoke opacity
    rgb: np.ndarray  # (H, W, 3) uint8 render
    sketch: np.ndarray  # (H, W) uint8 streamline sketch, 255 = stroke
    masked_sketch: np.ndarray  # (H, W) uint8 sketch occluded by the frame's smoke


class FrameDeriver:
    """Derives a scene's per-frame products with fixed sketch and mask settings.

    In two stages, because the render's gain is fitted to the whole clip (`render.fit_gain`):
    `flow(state)` gives the fields and the sketch of each frame while the scene runs, and
    `picture(...)` renders a frame and its masked sketch once the look is known.
    """

    def __init__(
        self,
        height: int,
        width: int,
        sketch_k: int,
        sketch_step: float,
        sketch_separation: float,
        mask_threshold: float,
        mask_dilation: float,
    ) -> None:
        self.size = (height, width)
        self.sketch_k = sketch_k
        self.step = sketch_step * min(height, width)  # fraction of the shorter side -> pixels
        self.separation = sketch_separation  # fraction of the shorter side, as streamline_sketch takes it
        self.mask_threshold = mask_threshold
        self.radius = dilation_radius(height, width, mask_dilation)

    def flow(self, state: SmokeState, lap: Callable[[str], None] | None = None) -> tuple[FrameFields, np.ndarray]:
        """Fields (image layout) and uint8 streamline sketch (H, W) of `state`; `lap` after psi and sketch."""
        lap = lap or (lambda stage: None)
        fields = frame_fields(state)  # image layout; solves for psi
        lap("psi")
        sketch = streamline_sketch(
            fields.u, fields.v, out_size=self.size, k=self.sketch_k, step=self.step, separation=self.separation
        )
        lap("sketch")
        return fields, sketch

    def picture(
        self, density: np.ndarray, sketch: np.ndarray, render: RenderParams, background: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha float32 (H, W), rgb uint8 (H, W, 3), masked sketch uint8 (H, W)) of an image-layout density."""
        bg = background_image(render, *self.size) if background is None else background
        alpha = smoke_alpha(density, render.gain)  # (H, W) opacity: the render and the mask
        rgb = composite(alpha, render, bg)
        masked = masked_sketch(sketch, alpha, threshold=self.mask_threshold, radius=self.radius)
        return alpha, rgb, masked

    def __call__(self, state: SmokeState, render: RenderParams) -> DerivedFrame:
        """All products of `state` rendered with a known look (both stages at once)."""
        fields, sketch = self.flow(state)
        alpha, rgb, masked = self.picture(fields.density, sketch, render)
        return DerivedFrame(fields, alpha, rgb, sketch, masked)
