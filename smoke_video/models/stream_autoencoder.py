"""An `AutoencoderKL` for the signed stream function ψ that remembers how ψ was normalised.

The stream-function autoencoder E_ψ / D_ψ of Dissertation Sec. 6.1.2 and Fig. 7.6 is a plain KL
autoencoder (Rombach et al. 2022) on one signed channel. Physical ψ (velocity x cells) has no
fixed range, so the model stores the dataset-wide scale `psi_scale` in its config: the encoder
sees ψ / psi_scale (in [-1, 1] for |ψ| <= psi_scale) and decoded samples map back to physical ψ
by multiplying with it. `psi_scale` travels with `save_pretrained` / `from_pretrained`.
"""

from __future__ import annotations

import torch
from diffusers import AutoencoderKL, ModelMixin  # noqa: F401 (diffusers' loader looks ModelMixin up in this module)
from diffusers.configuration_utils import register_to_config


class StreamFunctionAutoencoderKL(AutoencoderKL):
    """KL autoencoder (Kingma & Welling 2014; Rombach et al. 2022) for ψ with the ψ normalisation scale in its config."""

    @register_to_config
    def __init__(
        self,
        in_channels: int = 1,
        out_channels: int = 1,
        down_block_types: tuple[str, ...] = ("DownEncoderBlock2D",),
        up_block_types: tuple[str, ...] = ("UpDecoderBlock2D",),
        block_out_channels: tuple[int, ...] = (64,),
        layers_per_block: int = 1,
        act_fn: str = "silu",
        latent_channels: int = 4,
        norm_num_groups: int = 32,
        sample_size: int = 32,
        scaling_factor: float = 0.18215,
        shift_factor: float | None = None,
        latents_mean: tuple[float, ...] | None = None,
        latents_std: tuple[float, ...] | None = None,
        force_upcast: bool = True,
        use_quant_conv: bool = True,
        use_post_quant_conv: bool = True,
        mid_block_add_attention: bool = True,
        psi_scale: float = 1.0,  # physical |ψ| that maps to 1.0 at the encoder input (dataset-wide constant)
    ):
        if not psi_scale > 0.0:
            raise ValueError(f"StreamFunctionAutoencoderKL: expected psi_scale > 0, got {psi_scale}")
        super().__init__(
            in_channels=in_channels,
            out_channels=out_channels,
            down_block_types=down_block_types,
            up_block_types=up_block_types,
            block_out_channels=block_out_channels,
            layers_per_block=layers_per_block,
            act_fn=act_fn,
            latent_channels=latent_channels,
            norm_num_groups=norm_num_groups,
            sample_size=sample_size,
            scaling_factor=scaling_factor,
            shift_factor=shift_factor,
            latents_mean=latents_mean,
            latents_std=latents_std,
            force_upcast=force_upcast,
            use_quant_conv=use_quant_conv,
            use_post_quant_conv=use_post_quant_conv,
            mid_block_add_attention=mid_block_add_attention,
        )

    def normalize_psi(self, psi: torch.Tensor) -> torch.Tensor:
        """Physical ψ (B, 1, H, W) -> the encoder's input scale, ψ / psi_scale."""
        return psi / self.config.psi_scale

    def denormalize_psi(self, sample: torch.Tensor) -> torch.Tensor:
        """A decoded sample (B, 1, H, W) -> physical ψ, sample * psi_scale."""
        return sample * self.config.psi_scale
