"""Recolouring a render: the same smoke in another named colour over another named background (training augmentation).

A dataset frame is the renderer's Beer-Lambert blend rgb = bg + alpha (c - bg) (`render.composite`) of a named
background bg and smoke colour c with the scene's opacity alpha, and the scene records its look (`render_params` in
scene.json). So alpha comes back from the frame (least squares along c - bg; the PNG's 8-bit rounding leaves at most
0.5 / 255 / |c - bg| of error, |c - bg| >= `render.MIN_CONTRAST` by construction), and compositing the same alpha
with another look gives the frame the scene would have rendered with that look — exact, not an approximate colour
jitter. The prompt's colour and background words are rewritten to match; thickness (a property of alpha) and motion
stay true.

Why: the dataset draws one look per scene, so a 160-scene training split shows 49 of the vocabulary's colour x
background pairs, most of them a few times (red smoke on black: never). Autoencoders and the first-frame LDM trained
on it shifted the colour of unseen pairs to a neighbour (red -> orange, yellow -> orange, green -> yellow; BENCHMARKS.md
"Trained model"). `RecolouredDataset` adds `copies` recoloured versions of every sample, each with a look drawn as the
dataset draws one (`random_look`), from an RNG keyed by (seed, copy, sample): the same item every epoch and after a
resume, so cached latents stay valid.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_reader import SmokeDataset, _image_tensor
from smoke_video.sim.render import (
    BACKGROUNDS,
    MIN_CONTRAST,
    SMOKE_COLOURS,
    RenderParams,
    background_image,
    composite,
    contrast,
)


# Largest distance (RGB, [0, 1] units) of a pixel from the look's blend line for the frame to count as its render:
# 8-bit rounding alone leaves at most sqrt(3) * 0.5 / 255.
RENDER_TOLERANCE = 2.0 / 255.0
RECOLOURED_FIELDS = ("first_frame", "video")  # the RGB renders of a SmokeDataset sample


def render_opacity(rgb: np.ndarray, look: RenderParams) -> np.ndarray:
    """The opacity alpha (H, W) float32 in [0, 1] with which `look` renders the uint8 frame `rgb` (H, W, 3).

    Raises ValueError when some pixel lies farther than `RENDER_TOLERANCE` from the look's blend line (the frame is
    not a render of that look: wrong scene metadata, or an image that was processed after rendering).
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[-1] != 3:
        raise ValueError(f"render_opacity: expected a uint8 RGB frame (H, W, 3), got {rgb.dtype} {rgb.shape}")
    bg = background_image(look, *rgb.shape[:2])
    direction = np.asarray(SMOKE_COLOURS[look.smoke_colour], np.float32) - bg  # (H, W, 3): the blend line per row
    deviation = rgb.astype(np.float32) / np.float32(255.0) - bg
    alpha = np.sum(deviation * direction, axis=-1) / np.sum(direction * direction, axis=-1)
    alpha = np.clip(alpha, 0.0, 1.0).astype(np.float32)
    off = float(np.linalg.norm(deviation - alpha[..., None] * direction, axis=-1).max())
    if off > RENDER_TOLERANCE:
        raise ValueError(
            f"render_opacity: expected a render of {look.smoke_colour} smoke over a {look.background} background "
            f"(every pixel within {RENDER_TOLERANCE:.4f} of the blend), got a pixel {off:.4f} away"
        )
    return alpha


def recolour_render(rgb: np.ndarray, look: RenderParams, new_look: RenderParams) -> np.ndarray:
    """The uint8 frame (H, W, 3) that `new_look` renders with the opacity of `look`'s frame `rgb` (the renderer's
    own compositing, `render.composite`)."""
    alpha = render_opacity(rgb, look)
    return composite(alpha, new_look, background_image(new_look, *alpha.shape))


def recolour_prompt(prompt: str, look: RenderParams, new_look: RenderParams) -> str:
    """`prompt` ('<thickness> <colour> smoke <motion>, <background> background', `prompt.make_prompt`) with the
    colour and background words of `new_look`; the thickness and motion words stay."""
    head = f"{look.thickness} {look.smoke_colour} smoke "
    tail = f", {look.background} background"
    if not (prompt.startswith(head) and prompt.endswith(tail) and len(prompt) > len(head) + len(tail)):
        raise ValueError(
            f"recolour_prompt: expected a prompt '{head}<motion>{tail}' (make_prompt's form for this look), "
            f"got {prompt!r}"
        )
    motion = prompt[len(head) : len(prompt) - len(tail)]
    return f"{new_look.thickness} {new_look.smoke_colour} smoke {motion}, {new_look.background} background"


def random_look(rng: np.random.Generator, look: RenderParams) -> RenderParams:
    """`look` with a background and a smoke colour drawn as the dataset draws them (`render.random_render_params`:
    a uniform background, then a uniform colour among those at least `MIN_CONTRAST` from it); gain and thickness stay."""
    background = str(rng.choice(sorted(BACKGROUNDS)))
    colours = [c for c in sorted(SMOKE_COLOURS) if contrast(c, background) >= MIN_CONTRAST]
    return dataclasses.replace(look, smoke_colour=str(rng.choice(colours)), background=background)


def _to_uint8(image: torch.Tensor) -> np.ndarray:
    """(3, H, W) float in [-1, 1] (the reader's layout and scale, exact multiples of 1 / 127.5) -> uint8 (H, W, 3)."""
    return ((image + 1.0) * 127.5).round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()


class RecolouredDataset(Dataset):
    """A `SmokeDataset` followed by `copies` recoloured versions of each of its samples (see the module doc).

    Item i < n is sample i as the reader serves it; item k n + i (k = 1..copies) is sample i in the look drawn by
    `random_look` from `np.random.default_rng([seed, k, i])`, every RGB render of the sample (`first_frame`, each
    frame of `video`) recoloured alike and its prompt rewritten; every other field (sketches, ψ) is the sample's own.
    """

    def __init__(self, dataset: SmokeDataset, copies: int, seed: int = 0) -> None:
        if isinstance(copies, bool) or not isinstance(copies, int) or copies < 0:
            raise ValueError(f"RecolouredDataset: expected copies an int >= 0, got {copies!r}")
        self.dataset, self.copies, self.seed = dataset, copies, seed
        self.config = dataset.config  # the dataset's DatasetConfig, as SmokeDataset exposes it
        self._looks: dict[str, RenderParams] = {}

    def __len__(self) -> int:
        return len(self.dataset) * (1 + self.copies)

    def look(self, scene: str) -> RenderParams:
        """The recorded look (`render_params` of scene.json) of one scene of the dataset."""
        if scene not in self._looks:
            path = Path(self.dataset.root) / "scenes" / scene / sf.SCENE_JSON
            try:
                params = json.loads(path.read_text())["render_params"]
            except (OSError, json.JSONDecodeError, KeyError) as err:
                raise ValueError(f"RecolouredDataset: expected {path} with 'render_params', got {err!r}") from None
            self._looks[scene] = RenderParams(**params)
        return self._looks[scene]

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"RecolouredDataset: index {index} out of range for {len(self)} items")
        copy, base = divmod(index, len(self.dataset))
        sample = self.dataset[base]
        if copy == 0:
            return sample
        look = self.look(sample["scene"])
        new_look = random_look(np.random.default_rng([self.seed, copy, base]), look)
        out = dict(sample)
        out["prompt"] = recolour_prompt(sample["prompt"], look, new_look)
        for field in RECOLOURED_FIELDS:
            if field in sample:
                x = sample[field]
                frames = x if x.ndim == 4 else x[None]
                recoloured = [_image_tensor(recolour_render(_to_uint8(f), look, new_look)) for f in frames]
                out[field] = torch.stack(recoloured) if x.ndim == 4 else recoloured[0]
        return out
