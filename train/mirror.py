"""Mirror augmentation of video training clips: a clip seen in a left-right mirror is another clip of the same physics.

Buoyancy is vertical and neither the simulator nor the physics guide has a handedness, so a clip flipped left to
right is a valid clip once everything that carries a direction follows it:

- the frames, the first frame, the cached physics guide and the sketches are flipped along their width;
- the velocity (u, v) at x becomes (-u, v) at the mirrored point, so the stream function (u = dψ/dy,
  v = -dψ/dx) becomes -ψ of the mirrored point. ψ's samples are the nodes at each pixel's top-left corner
  (docs/conventions.md), W + 1 node columns of which the last, on the wall, is 0 (`psi_image.psi_nodes`): mirrored,
  node column c is node column W - c, so the array's first column is the wall's 0 and the rest are the flipped
  array's first W - 1 columns, negated. (Our scenes hold ψ = 0 on every wall, so nothing is lost.)
- the ψ image is made again from the mirrored ψ as the reader makes it (`dataset_reader.condition_psi_images`);
- the prompt's directions swap left and right (`sim/prompt.py` names them: "up and left", "rightward", ...).
"""

from __future__ import annotations

import re

import torch

from smoke_video.sim.dataset_reader import condition_psi_images


FLIPPED_KEYS = ("video", "first_frame", "guide", "sketch", "masked_sketch")  # image tensors (..., H, W)
_SIDES = re.compile(r"\b(left|right)(ward)?\b")


def mirror_prompt(prompt: str) -> str:
    """`prompt` with left and right swapped ("drifting up and left" -> "drifting up and right")."""
    return _SIDES.sub(lambda m: ("right" if m.group(1) == "left" else "left") + (m.group(2) or ""), prompt)


def mirror_psi(psi: torch.Tensor) -> torch.Tensor:
    """The stream function (..., H, W) of the left-right mirrored flow (see the module docstring)."""
    flipped = -psi.flip(-1)
    return torch.cat([torch.zeros_like(flipped[..., :1]), flipped[..., :-1]], dim=-1)


def mirror_clips(batch: dict, rows: torch.Tensor) -> dict:
    """A copy of a video reader batch (collated) with the clips of `rows` (B,) bool mirrored left to right."""
    rows = torch.as_tensor(rows, dtype=torch.bool)
    if rows.ndim != 1 or rows.shape[0] != len(batch["prompt"]):
        raise ValueError(
            f"mirror_clips: expected rows (B,) for a batch of {len(batch['prompt'])}, got {tuple(rows.shape)}"
        )
    if not bool(rows.any()):
        return batch
    out = dict(batch)
    for key in FLIPPED_KEYS:
        if key in batch:
            value = batch[key].clone()
            value[rows] = value[rows].flip(-1)
            out[key] = value
    if "psi" in batch:
        psi = batch["psi"].clone()
        psi[rows] = mirror_psi(psi[rows])
        out["psi"] = psi
        if "psi_image" in batch:
            image = batch["psi_image"].clone()
            image[rows] = condition_psi_images(psi[rows][:, :, 0].cpu().numpy()).to(image.device)
            out["psi_image"] = image
    out["prompt"] = [mirror_prompt(p) if r else p for p, r in zip(batch["prompt"], rows.tolist())]
    return out
