"""`SmokeVideoPipeline` component configs: the "tiny" and "sd15" presets, user overrides, and random-weight builds.

A config is a JSON-able dict with one entry per pipeline component (the keys of `COMPONENT_KEYS`), each the
keyword arguments of that component's class:

- `psi_cond_vae`, `frame_cond_vae`: `AutoencoderKL` for sketches / masked sketches (1 channel);
- `psi_vae`: `StreamFunctionAutoencoderKL` for ψ (1 signed channel, `psi_scale` in its config);
- `frame_vae`: `AutoencoderKL` for smoke frames (3 channels), the first-frame LDM's target;
- `psi_unet`, `frame_unet`: `UNet2DModel`; `in_channels` / `out_channels` default to what the VAEs imply;
- `*_scheduler`, `scheduler`: a diffusers scheduler config; `"_class_name"` picks the class (default DDIM);
- `vae`, `text_encoder` (a `CLIPTextConfig`), `tokenizer` (`{"model_max_length": n}`: the offline tokenizer);
- `unet`: `{"unet2d": UNet2DConditionModel kwargs, "motion_adapter": MotionAdapter kwargs,
  "first_frame_conditioning": bool, "motion_control_timestep_threshold": int}` -> `UNetMotionControlModel`;
- `motion_control_adapter`: `MotionControlAdapter` kwargs.

The video model's numbers come from the video engineer's model modules (`tiny_*_config`, `sd15_*_config`).
A user config is a preset name, a dict, or a JSON/YAML path; a dict may name a `"preset"` to start from and
override any component's keys (one level deep), and may name `"pretrained"` local folders to load whole stages
from (see `SmokeVideoPipeline.from_config`).
"""

from __future__ import annotations

import copy
import json
import os
from typing import Any

import diffusers
import torch
from diffusers import AutoencoderKL, DDIMScheduler, UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from transformers import CLIPTextConfig, CLIPTextModel

from smoke_video.models import motion_control_adapter as omcm
from smoke_video.models import unet_motion_control as video_unet
from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines import video_components
from smoke_video.text import build_offline_clip_tokenizer


COMPONENT_KEYS = (
    "psi_cond_vae",
    "psi_vae",
    "psi_unet",
    "psi_scheduler",
    "frame_cond_vae",
    "frame_vae",
    "frame_unet",
    "frame_scheduler",
    "vae",
    "text_encoder",
    "tokenizer",
    "unet",
    "motion_control_adapter",
    "scheduler",
)
META_KEYS = ("preset", "pretrained")
PRETRAINED_STAGES = ("stream", "first_frame", "video")


def _scheduler_config() -> dict:
    """The video pipeline's DDIM settings (AnimateDiff's; "linspace" starts near t = 999), used by every stage."""
    scheduler = video_components.tiny_scheduler()
    return {
        "_class_name": type(scheduler).__name__,
        **{k: v for k, v in scheduler.config.items() if not k.startswith("_")},
    }


def _vae(in_channels: int, block_out_channels: list[int], norm_num_groups: int, sample_size: int) -> dict:
    """`AutoencoderKL` kwargs: one encoder/decoder block per channel entry, 4 latent channels (SD's layout)."""
    n = len(block_out_channels)
    return {
        "in_channels": in_channels,
        "out_channels": in_channels,
        "down_block_types": ["DownEncoderBlock2D"] * n,
        "up_block_types": ["UpDecoderBlock2D"] * n,
        "block_out_channels": block_out_channels,
        "layers_per_block": 1 if norm_num_groups < 32 else 2,
        "latent_channels": 4,
        "norm_num_groups": norm_num_groups,
        "sample_size": sample_size,
    }


def _ldm_unet(block_out_channels: list[int], norm_num_groups: int, sample_size: int, layers: int, heads: int) -> dict:
    """`UNet2DModel` kwargs of an LDM denoiser (Rombach et al. 2022): self-attention below the top level."""
    n = len(block_out_channels)
    return {
        "sample_size": sample_size,
        "block_out_channels": block_out_channels,
        "down_block_types": ["DownBlock2D"] + ["AttnDownBlock2D"] * (n - 1),
        "up_block_types": ["AttnUpBlock2D"] * (n - 1) + ["UpBlock2D"],
        "layers_per_block": layers,
        "attention_head_dim": heads,
        "norm_num_groups": norm_num_groups,
    }


def tiny_config() -> dict:
    """Tiny random components (64x64 frames, 8x8 latents) for tests and CPU smoke runs."""
    vae_channels, groups = [8, 8, 8, 8], 2  # VAE scale factor 8, as the OMCM's downscale_factor expects
    return {
        "psi_cond_vae": _vae(1, vae_channels, groups, 64),
        "psi_vae": {**_vae(1, vae_channels, groups, 64), "psi_scale": 1.0},
        "psi_unet": _ldm_unet([8, 16], groups, 8, 1, 4),
        "psi_scheduler": _scheduler_config(),
        "frame_cond_vae": _vae(1, vae_channels, groups, 64),
        "frame_vae": _vae(3, vae_channels, groups, 64),
        "frame_unet": _ldm_unet([8, 16], groups, 8, 1, 4),
        "frame_scheduler": _scheduler_config(),
        "vae": video_components.tiny_vae_config(),
        "text_encoder": video_components.tiny_text_encoder_config(len(build_offline_clip_tokenizer())),
        "tokenizer": {"model_max_length": 77},
        "unet": {
            "unet2d": video_unet.tiny_unet2d_config(),
            "motion_adapter": video_unet.tiny_motion_adapter_config(),
            "first_frame_conditioning": True,
            "motion_control_timestep_threshold": 700,
        },
        "motion_control_adapter": omcm.tiny_config(),
        "scheduler": _scheduler_config(),
    }


def sd15_config() -> dict:
    """Stable Diffusion 1.5-sized architecture (random weights): SD VAE, CLIP ViT-L/14 text encoder, SD U-Net."""
    sd_vae = [128, 256, 512, 512]
    return {
        "psi_cond_vae": _vae(1, sd_vae, 32, 384),
        "psi_vae": {**_vae(1, sd_vae, 32, 384), "psi_scale": 1.0},
        "psi_unet": _ldm_unet([224, 448, 672, 896], 32, 48, 2, 32),
        "psi_scheduler": _scheduler_config(),
        "frame_cond_vae": _vae(1, sd_vae, 32, 384),
        "frame_vae": _vae(3, sd_vae, 32, 384),
        "frame_unet": _ldm_unet([224, 448, 672, 896], 32, 48, 2, 32),
        "frame_scheduler": _scheduler_config(),
        "vae": _vae(3, sd_vae, 32, 512),
        "text_encoder": {
            "vocab_size": 49408,
            "hidden_size": 768,
            "intermediate_size": 3072,
            "num_hidden_layers": 12,
            "num_attention_heads": 12,
            "max_position_embeddings": 77,
            "hidden_act": "quick_gelu",
            "projection_dim": 768,
        },
        "tokenizer": {"model_max_length": 77},
        "unet": {
            "unet2d": video_unet.sd15_unet2d_config(),
            "motion_adapter": video_unet.sd15_motion_adapter_config(),
            "first_frame_conditioning": True,
            "motion_control_timestep_threshold": 700,
        },
        "motion_control_adapter": omcm.sd15_config(),
        "scheduler": _scheduler_config(),
    }


PRESETS = {"tiny": tiny_config, "sd15": sd15_config}


def _read_config_file(path: str | os.PathLike) -> dict:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"config: expected a preset name {sorted(PRESETS)}, a dict or a JSON/YAML file, got {path!r}")
    with open(path, encoding="utf-8") as f:
        if path.endswith((".yaml", ".yml")):
            import yaml

            loaded = yaml.safe_load(f)
        elif path.endswith(".json"):
            loaded = json.load(f)
        else:
            raise ValueError(f"config: expected a .json, .yaml or .yml file, got {path!r}")
    if not isinstance(loaded, dict):
        raise ValueError(f"config: expected a mapping at the top of {path!r}, got {type(loaded).__name__}")
    return loaded


def resolve_config(config: str | os.PathLike | dict) -> dict:
    """Preset name / dict / JSON-YAML path -> a full config dict (preset, then one-level overrides)."""
    if isinstance(config, str) and config in PRESETS:
        return PRESETS[config]()
    if isinstance(config, (str, os.PathLike)):
        config = _read_config_file(config)
    if not isinstance(config, dict):
        raise ValueError(f"config: expected a preset name, a dict or a path, got {type(config).__name__}")
    config = copy.deepcopy(config)
    unknown = sorted(set(config) - set(COMPONENT_KEYS) - set(META_KEYS))
    if unknown:
        raise ValueError(f"config: expected keys from {list(COMPONENT_KEYS) + list(META_KEYS)}, got unknown {unknown}")
    preset = config.pop("preset", "tiny")
    if preset not in PRESETS:
        raise ValueError(f"config['preset']: expected one of {sorted(PRESETS)}, got {preset!r}")
    resolved = PRESETS[preset]()
    pretrained = config.pop("pretrained", None) or {}
    bad_stages = sorted(set(pretrained) - set(PRETRAINED_STAGES))
    if bad_stages:
        raise ValueError(f"config['pretrained']: expected stages from {list(PRETRAINED_STAGES)}, got {bad_stages}")
    for key, override in config.items():
        if not isinstance(override, dict):
            raise ValueError(f"config[{key!r}]: expected a dict of keyword arguments, got {type(override).__name__}")
        resolved[key].update(override)
    if pretrained:
        resolved["pretrained"] = dict(pretrained)
    return resolved


def build_scheduler(config: dict) -> SchedulerMixin:
    """A diffusers scheduler from its config; `_class_name` (default "DDIMScheduler") names the class."""
    config = dict(config)
    name = config.pop("_class_name", DDIMScheduler.__name__)
    cls = getattr(diffusers, name, None)
    if not (isinstance(cls, type) and issubclass(cls, SchedulerMixin)):
        raise ValueError(f"scheduler _class_name: expected a diffusers scheduler class, got {name!r}")
    return cls.from_config(config)


def _ldm_unet_model(config: dict, vae: dict, cond_vae: dict) -> UNet2DModel:
    """The condition-concatenated U-Net: in = target + condition latent channels, out = target latent channels."""
    config = {
        "in_channels": vae["latent_channels"] + cond_vae["latent_channels"],
        "out_channels": vae["latent_channels"],
        **config,
    }
    return UNet2DModel(**config)


def _video_unet(config: dict, seed: int) -> UNetMotionControlModel:
    """Image U-Net + AnimateDiff motion adapter -> `UNetMotionControlModel`, first-frame channels random too."""
    config = dict(config)
    unet2d_config, motion_adapter_config = config.pop("unet2d"), config.pop("motion_adapter")
    return video_components.build_video_unet(unet2d_config, motion_adapter_config, seed, **config)[0]


def build_components(config: dict, seed: int = 0) -> dict[str, Any]:
    """Random-weight components (the `SmokeVideoPipeline.__init__` keywords) from a resolved config.

    Like diffusers' `get_dummy_components`: `torch.manual_seed(seed)` before each model, inside
    `torch.random.fork_rng()` so the caller's global RNG state is left as it was.
    """
    tokenizer = build_offline_clip_tokenizer(**config["tokenizer"])
    text_config = dict(config["text_encoder"])
    if text_config.get("vocab_size", 0) < len(tokenizer):
        raise ValueError(
            f"text_encoder.vocab_size: expected >= the tokenizer's {len(tokenizer)} tokens, got {text_config.get('vocab_size')}"
        )
    ids = {
        "bos_token_id": tokenizer.bos_token_id,
        "eos_token_id": tokenizer.eos_token_id,
        "pad_token_id": tokenizer.pad_token_id,
    }
    text_config.update(ids)  # CLIP pools at the eos token: ids must be the tokenizer's
    builders = {
        "psi_cond_vae": lambda: AutoencoderKL(**config["psi_cond_vae"]),
        "psi_vae": lambda: StreamFunctionAutoencoderKL(**config["psi_vae"]),
        "psi_unet": lambda: _ldm_unet_model(config["psi_unet"], config["psi_vae"], config["psi_cond_vae"]),
        "frame_cond_vae": lambda: AutoencoderKL(**config["frame_cond_vae"]),
        "frame_vae": lambda: AutoencoderKL(**config["frame_vae"]),
        "frame_unet": lambda: _ldm_unet_model(config["frame_unet"], config["frame_vae"], config["frame_cond_vae"]),
        "vae": lambda: AutoencoderKL(**config["vae"]),
        "text_encoder": lambda: CLIPTextModel(CLIPTextConfig(**text_config)),
        "unet": lambda: _video_unet(config["unet"], seed),
        "motion_control_adapter": lambda: MotionControlAdapter(**config["motion_control_adapter"]),
    }
    components: dict[str, Any] = {}
    with torch.random.fork_rng(devices=[]):
        for name, build in builders.items():
            torch.manual_seed(seed)
            components[name] = build()
    components["tokenizer"] = tokenizer
    for name in ("psi_scheduler", "frame_scheduler", "scheduler"):
        components[name] = build_scheduler(config[name])
    return {key: components[key] for key in COMPONENT_KEYS}
