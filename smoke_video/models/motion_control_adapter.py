"""The Object Motion Control Module (OMCM) of MotionCtrl (Wang et al. 2024), fed with the colour-mapped stream function.

Architecture: diffusers' T2I-Adapter `FullAdapter` (Mou et al. 2023) applied to every frame independently —
pixel-unshuffle by the VAE's scale factor, `conv_in`, then one stage of residual blocks per U-Net down block,
each stage after the first halving the resolution. Stage `i` therefore has the channels and the spatial size
of the hidden states of down block `i` *before* its downsampler, which is where
`UNetMotionControlModel` adds it (MotionCtrl's fusion, dissertation §7.1.3).

Input convention: control images as float in [0, 1], either one image per frame `(B, C, F, H, W)` or one image
`(B, C, H, W)` shared by all frames. H and W are image pixels (not latents) and must be divisible by
`downscale_factor`. `condition` names what the images are: `"psi_image"` (RGB ψ colour maps, C = 3, made by
`smoke_video.psi_image.psi_to_condition_rgb`, the one normalisation rule of training and inference) or
`"sketch"` (the streamline sketch, C = 1, strokes 1: the VidSketch-style baseline through the same adapter).
`adapter_input_from_frames` is the one conversion from the dataset reader's frames-first layout.

Initialisation: with `zero_output_convs=False`, T2I-Adapter's default (no zero-initialised output projections), as
in MotionCtrl, whose OMCM is trained from scratch; a freshly built adapter then already changes the U-Net's
prediction (the random presets rely on that). With `zero_output_convs=True` every stage ends in a 1x1 convolution
initialised to zero (ControlNet's "zero convolution"), so a new adapter outputs exactly 0 and training starts from
the uncontrolled model: a default-initialised adapter raised the tiny model's validation loss 2.7x at t >= 750
and training first spent itself suppressing that into a ψ-independent bias (a calibration run's measurement).
"""

from __future__ import annotations

import torch
from diffusers import ModelMixin  # noqa: F401 (diffusers' pipeline loader looks ModelMixin up in this module)
from diffusers.configuration_utils import register_to_config
from diffusers.models.adapter import T2IAdapter


CONDITIONS = {"psi_image": 3, "sketch": 1}  # condition -> image channels


def adapter_input_from_frames(images: torch.Tensor, value_range: tuple[float, float] = (-1.0, 1.0)) -> torch.Tensor:
    """The dataset reader's frames-first images -> the adapter's layout: `(B, F, C, H, W)` -> `(B, C, F, H, W)` in [0, 1].

    `value_range` is the range of the input values: `(-1, 1)` for the reader's RGB images (`psi_image`, frames),
    `(0, 1)` for its sketches. A single clip `(F, C, H, W)` becomes `(1, C, F, H, W)`.
    """
    if images.ndim == 4:
        images = images[None]
    if images.ndim != 5:
        raise ValueError(
            f"adapter_input_from_frames: expected (B, F, C, H, W) or (F, C, H, W), got {tuple(images.shape)}"
        )
    low, high = value_range
    if not high > low:
        raise ValueError(
            f"adapter_input_from_frames: expected value_range (low, high) with high > low, got {value_range}"
        )
    unit = (images.float() - low) / (high - low)
    return unit.clamp_(0.0, 1.0).permute(0, 2, 1, 3, 4).contiguous()  # (B, C, F, H, W)


class MotionControlAdapter(T2IAdapter):
    r"""MotionCtrl's OMCM: per-frame T2I-Adapter features of the ψ colour map, one map per U-Net down block.

    Args:
        in_channels (`int`, defaults to 3): channels of the control image (3: RGB ψ colour map; 1: sketch).
        channels (`list[int]`): output channels of each stage; must equal the video U-Net's `block_out_channels`.
        num_res_blocks (`int`, defaults to 2): residual blocks per stage.
        downscale_factor (`int`, defaults to 8): pixel-unshuffle factor; must equal the VAE's scale factor so that
            stage 0 has the latent resolution.
        adapter_type (`str`, defaults to `"full_adapter"`): only `"full_adapter"` keeps stage sizes aligned with
            the SD-style down blocks, so other types are refused.
        zero_output_convs (`bool`, defaults to `False`): end every stage in a zero-initialised 1x1 convolution, so
            a new adapter outputs exactly 0 (see the module docstring). Training scripts build it with `True`.
        condition (`str`, defaults to `"psi_image"`): what the control images are, `"psi_image"` (needs
            `in_channels=3`) or `"sketch"` (`in_channels=1`); recorded in the config for the pipelines.
    """

    @register_to_config
    def __init__(
        self,
        in_channels: int = 3,
        channels: list[int] = [320, 640, 1280, 1280],
        num_res_blocks: int = 2,
        downscale_factor: int = 8,
        adapter_type: str = "full_adapter",
        zero_output_convs: bool = False,
        condition: str = "psi_image",
    ):
        if condition not in CONDITIONS or in_channels != CONDITIONS[condition]:
            raise ValueError(
                f"MotionControlAdapter: expected condition in {sorted(CONDITIONS)} with in_channels "
                f"{CONDITIONS}, got condition={condition!r}, in_channels={in_channels}"
            )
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
        self.output_convs = None
        if zero_output_convs:
            self.output_convs = torch.nn.ModuleList(torch.nn.Conv2d(c, c, kernel_size=1) for c in channels)
            for conv in self.output_convs:
                torch.nn.init.zeros_(conv.weight)
                torch.nn.init.zeros_(conv.bias)

    def _stages(self, x: torch.Tensor) -> list[torch.Tensor]:
        """T2I-Adapter stages of `(N, C, H, W)` images, then the output convolutions if configured."""
        features = super().forward(x)  # each (N, C_i, H_i, W_i)
        if self.output_convs is None:
            return features
        return [conv(feat) for conv, feat in zip(self.output_convs, features)]

    def forward(self, psi_images: torch.Tensor, num_frames: int | None = None) -> list[torch.Tensor]:
        r"""Encode control images into one feature map per down block, each `(B * F, C_i, H / (d * 2**i), W / (d * 2**i))`.

        Args:
            psi_images (`torch.Tensor`): `(B, C, F, H, W)` per-frame control images (ψ colour maps, or sketches for
                `condition="sketch"`), or `(B, C, H, W)` one image for every frame, float in [0, 1].
            num_frames (`int`, *optional*): frames to broadcast a single `(B, C, H, W)` image over; required then,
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
            features = self._stages(psi_images)  # each (B, C_i, H_i, W_i)
            return [feat.repeat_interleave(num_frames, dim=0) for feat in features]  # each (B * F, C_i, H_i, W_i)
        batch, _, frames = psi_images.shape[:3]
        if num_frames is not None and num_frames != frames:
            raise ValueError(f"MotionControlAdapter: expected {num_frames} frames, got {frames}")
        x = psi_images.permute(0, 2, 1, 3, 4).reshape(batch * frames, c, height, width)  # (B * F, 3, H, W)
        return self._stages(x)
