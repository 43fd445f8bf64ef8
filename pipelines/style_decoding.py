"""A styled video decodes with the style base's autoencoder, when the two autoencoders share one latent space.

The style step restyles the first frame through its img2img base (`style_base/`), whose autoencoder may carry a
decoder fine-tuned on the styles (`train_autoencoder.py --train_decoder_only --style_copies`, the shipped model's
`style_base/vae`). The video stage encodes the styled frame and decodes its frames with its own autoencoder, whose
decoder never saw paper or ink: the style then fades and tints frame by frame. When the style base's autoencoder
has the video's encoder, quant_conv and latent scale (the same latent space: only the decoder differs), the video
stage can decode a styled video with it instead; `decoding_with_style` swaps it in for one call.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import torch


LATENT_SPACE = ("encoder.", "quant_conv.")  # the weights that define an autoencoder's latent space


def latent_space_differences(ours: Any, theirs: Any) -> list[str]:
    """What keeps two diffusers autoencoders from sharing one latent space: the encoder / quant_conv weights that
    differ (or are missing) and a differing `scaling_factor` / `shift_factor`; [] when they share it."""
    a, b = ours.state_dict(), theirs.state_dict()
    differ = [k for k in sorted(a) if k.startswith(LATENT_SPACE) and (k not in b or not torch.equal(a[k], b[k]))]
    for field in ("scaling_factor", "shift_factor"):
        if getattr(ours.config, field, None) != getattr(theirs.config, field, None):
            differ.append(f"config.{field}")
    return differ


@contextlib.contextmanager
def decoding_with_style(video_pipeline: Any, style: Any) -> Iterator[bool]:
    """Inside, `video_pipeline` encodes and decodes with the style step's base autoencoder when `style` (a
    `LoRAStyleStep` or None) has one on the video's own latent space; yields whether it swapped. Restored after."""
    style_vae = getattr(getattr(style, "pipeline", None), "vae", None)
    video_vae = getattr(video_pipeline, "vae", None)
    swap = (
        style_vae is not None
        and video_vae is not None
        and style_vae is not video_vae
        and type(style_vae) is type(video_vae)
        and not latent_space_differences(video_vae, style_vae)
    )
    if not swap:
        yield False
        return
    video_pipeline.vae = style_vae
    try:
        yield True
    finally:
        video_pipeline.vae = video_vae
