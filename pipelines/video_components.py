"""Random-weight components of `MotionControlVideoPipeline` for the "tiny" preset (tests, CPU smoke runs, benchmark).

Built like diffusers' `get_dummy_components`: `torch.manual_seed(seed)` before each model, so the same seed gives
the same weights. The U-Net / motion adapter / OMCM configs come from `smoke_video.models`; the VAE and text
encoder configs are here. Also returns the plain `unet2d` + `motion_adapter` pair, so diffusers'
`AnimateDiffPipeline` can be built from identical weights (benchmark reference, baseline "AnimateDiff").
"""

from __future__ import annotations

import torch
from diffusers import AutoencoderKL, DDIMScheduler, MotionAdapter, UNet2DConditionModel
from transformers import CLIPTextConfig, CLIPTextModel

from smoke_video.models import motion_control_adapter, unet_motion_control
from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.text import build_offline_clip_tokenizer


def tiny_vae_config() -> dict:
    """A 4-level `AutoencoderKL` (scale factor 8, like SD's) with 8 channels per level."""
    return {
        "in_channels": 3,
        "out_channels": 3,
        "down_block_types": ["DownEncoderBlock2D"] * 4,
        "up_block_types": ["UpDecoderBlock2D"] * 4,
        "block_out_channels": [8, 8, 8, 8],
        "layers_per_block": 1,
        "latent_channels": 4,
        "norm_num_groups": 2,
        "sample_size": 64,
    }


def tiny_text_encoder_config(vocab_size: int) -> dict:
    """A 2-layer CLIP text encoder whose width matches `tiny_unet2d_config()['cross_attention_dim']`."""
    return {
        "vocab_size": vocab_size,
        "hidden_size": 32,
        "intermediate_size": 37,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "max_position_embeddings": 77,
        "layer_norm_eps": 1e-5,
        "bos_token_id": 0,
        "eos_token_id": 1,
        "pad_token_id": 1,
    }


def tiny_scheduler() -> DDIMScheduler:
    """DDIM with AnimateDiff's settings; "linspace" spacing puts the first step near t = 999 (above the threshold)."""
    return DDIMScheduler(
        beta_start=0.00085,
        beta_end=0.012,
        beta_schedule="linear",
        clip_sample=False,
        timestep_spacing="linspace",
        steps_offset=1,
    )


def build_video_unet(
    unet2d_config: dict, motion_adapter_config: dict, seed: int, **unet_kwargs
) -> tuple[UNetMotionControlModel, UNet2DConditionModel, MotionAdapter]:
    """Random image U-Net + AnimateDiff adapter (seeded) -> `UNetMotionControlModel` with random condition channels.

    `unet_kwargs` go to `UNetMotionControlModel.from_unet2d`; the two base models are returned too.
    """
    torch.manual_seed(seed)
    unet2d = UNet2DConditionModel(**unet2d_config)
    torch.manual_seed(seed)
    motion_adapter = MotionAdapter(**motion_adapter_config)
    unet = UNetMotionControlModel.from_unet2d(unet2d, motion_adapter, **unet_kwargs)
    torch.manual_seed(seed)
    randomize_condition_channels(unet)  # zero at conversion; random like every other weight
    return unet, unet2d, motion_adapter


def tiny_video_components(seed: int = 0) -> dict:
    """All `MotionControlVideoPipeline` components plus `unet2d` and `motion_adapter` (pop them before building)."""
    tokenizer = build_offline_clip_tokenizer()
    unet, unet2d, motion_adapter = build_video_unet(
        unet_motion_control.tiny_unet2d_config(), unet_motion_control.tiny_motion_adapter_config(), seed
    )
    torch.manual_seed(seed)
    adapter = MotionControlAdapter(**motion_control_adapter.tiny_config())
    torch.manual_seed(seed)
    vae = AutoencoderKL(**tiny_vae_config())
    torch.manual_seed(seed)
    text_encoder = CLIPTextModel(CLIPTextConfig(**tiny_text_encoder_config(len(tokenizer))))
    return {
        "vae": vae,
        "text_encoder": text_encoder,
        "tokenizer": tokenizer,
        "unet": unet,
        "motion_control_adapter": adapter,
        "scheduler": tiny_scheduler(),
        "unet2d": unet2d,
        "motion_adapter": motion_adapter,
    }


def randomize_condition_channels(unet: UNetMotionControlModel) -> None:
    """Give the zero-initialised first-frame channels of a converted `conv_in` random weights (a stand-in for training)."""
    weight = unet.conv_in.weight  # (C_out, 2C + 1, 3, 3)
    latent = unet.config.out_channels
    with torch.no_grad():
        weight[:, latent:] = torch.randn_like(weight[:, latent:]) * weight[:, :latent].std()
