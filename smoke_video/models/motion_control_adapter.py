"""The Object Motion Control Module (OMCM) of MotionCtrl (Wang et al. 2024), fed with the colour-mapped stream function.

Architecture: diffusers' T2I-Adapter `FullAdapter` (Mou et al. 2023) applied to every frame independently —
pixel-unshuffle by the VAE's scale factor, `conv_in`, then one stage of residual blocks per U-Net down block,
each stage after the first halving the resolution. Stage `i` therefore has the channels and the spatial size
of the hidden states of down block `i` *before* its downsampler, which is where
`UNetMotionControlModel` adds it (MotionCtrl's fusion, dissertation §7.1.3).

Input convention: RGB ψ images as float in [0, 1] (the output of `smoke_video.psi_image.psi_to_rgb` divided
by 255), either one image per frame `(B, 3, F, H, W)` or one image `(B, 3, H, W)` shared by all frames.
H and W are image pixels (not latents) and must be divisible by `downscale_factor`.

Initialisation: T2I-Adapter's default (no zero-initialised output projections), as in MotionCtrl, whose OMCM is
trained from scratch. A freshly built adapter therefore already changes the U-Net's prediction; a converted
real-weights model starts from the base model only once the adapter is trained or `motion_scale=0`.
"""

from __future__ import annotations

import torch
from diffusers import ModelMixin  # noqa: F401 (diffusers' pipeline loader looks ModelMixin up in this module)
from diffusers.configuration_utils import register_to_config
from diffusers.models.adapter import T2IAdapter


class MotionControlAdapter(T2IAdapter):
    r"""MotionCtrl's OMCM: per-frame T2I-Adapter features of the ψ colour map, one map per U-Net down block.

    Args:
        in_channels (`int`, defaults to 3): channels of the control image (RGB ψ colour map).
        channels (`list[int]`): output channels of each stage; must equal the video U-Net's `block_out_channels`.
        num_res_blocks (`int`, defaults to 2): residual blocks per stage.
        downscale_factor (`int`, defaults to 8): pixel-unshuffle factor; must equal the VAE's scale factor so that
            stage 0 has the latent resolution.
        adapter_type (`str`, defaults to `"full_adapter"`): only `"full_adapter"` keeps stage sizes aligned with
            the SD-style down blocks, so other types are refused.
    """

    @register_to_config
    def __init__(
        self,
        in_channels: int = 3,
        channels: list[int] = [320, 640, 1280, 1280],
        num_res_blocks: int = 2,
        downscale_factor: int = 8,
        adapter_type: str = "full_adapter",
    ):
        if adapter_type != "full_adapter":
            raise ValueError(
                f"MotionControlAdapter: expected adapter_type='full_adapter' (stages aligned with the U-Net down "
                f"blocks), got {adapter_type!r}"
            )
        super().__init__(
            in_channels=in_channels,
            channels=list(channels),
            num_res_blocks=num_res_blocks,
            downscale_factor=downscale_factor,
            adapter_type=adapter_type,
        )

    def forward(self, psi_images: torch.Tensor, num_frames: int | None = None) -> list[torch.Tensor]:
        r"""Encode ψ images into one feature map per down block, each `(B * F, C_i, H / (d * 2**i), W / (d * 2**i))`.

        Args:
            psi_images (`torch.Tensor`): `(B, 3, F, H, W)` per-frame colour maps, or `(B, 3, H, W)` one colour map
                for every frame, float in [0, 1].
            num_frames (`int`, *optional*): frames to broadcast a single `(B, 3, H, W)` image over; required then,
                and must equal F for a 5-D input when given.

        Returns:
            `list[torch.Tensor]`: frame-major-within-batch rows `b * F + f`, the layout `UNetMotionModel` uses.
        """
        d = self.config.downscale_factor
        c = self.config.in_channels
        if psi_images.ndim not in (4, 5) or psi_images.shape[1] != c:
            raise ValueError(
                f"MotionControlAdapter: expected (B, {c}, F, H, W) or (B, {c}, H, W), got {tuple(psi_images.shape)}"
            )
        height, width = psi_images.shape[-2:]
        if height % d or width % d:
            raise ValueError(f"MotionControlAdapter: expected H and W divisible by {d}, got {height}x{width}")
        if psi_images.ndim == 4:
            if num_frames is None or num_frames < 1:
                raise ValueError(
                    f"MotionControlAdapter: a single ψ image (B, {c}, H, W) needs num_frames >= 1, got {num_frames}"
                )
            # Encode the shared image once, then repeat its features for every frame.
            features = super().forward(psi_images)  # each (B, C_i, H_i, W_i)
            return [feat.repeat_interleave(num_frames, dim=0) for feat in features]  # each (B * F, C_i, H_i, W_i)
        batch, _, frames = psi_images.shape[:3]
        if num_frames is not None and num_frames != frames:
            raise ValueError(f"MotionControlAdapter: expected {num_frames} frames, got {frames}")
        x = psi_images.permute(0, 2, 1, 3, 4).reshape(batch * frames, c, height, width)  # (B * F, 3, H, W)
        return super().forward(x)
