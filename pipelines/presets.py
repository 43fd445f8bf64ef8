"""`SmokeVideoPipeline` configuration in one place: the stages, the "tiny" and "sd15" presets, user overrides.

Plain data, no torch: the command line lists the preset names without loading diffusers, and
`smoke_video.pipelines.components` builds random-weight models from what is resolved here.

A config is a JSON-able dict with one entry per pipeline component (the keys of `COMPONENT_KEYS`, stage by stage
as `STAGES` lists them), each the keyword arguments of that component's class:

- stage "stream" (prefix `psi_`): `psi_cond_vae` (`AutoencoderKL`, 1-channel sketches), `psi_vae`
  (`StreamFunctionAutoencoderKL`, signed ψ, `psi_scale` in its config), `psi_unet` (`UNet2DModel`;
  `in_channels` / `out_channels` default to what the VAEs imply), `psi_scheduler`;
- stage "first_frame" (prefix `frame_`): `frame_cond_vae` (masked sketches), `frame_vae` (3-channel smoke
  frames), `frame_text_encoder` (a `CLIPTextConfig` of a `CLIPTextModelWithProjection`; `vocab_size` None = the
  tokenizer's size, `projection_dim` None = the frame U-Net's time-embedding width), `frame_tokenizer` (like
  `tokenizer`), `frame_unet` (a `UNet2DModel` with `class_embed_type="identity"`: the projected pooled prompt
  embedding is added to its time embedding), `frame_scheduler`;
- stage "video" (no prefix, the SD names): `vae`, `text_encoder` (a `CLIPTextConfig`; `vocab_size` None = the
  tokenizer's size), `tokenizer` (`{"model_max_length": n}`: the offline tokenizer), `unet` (`{"unet2d":
  UNet2DConditionModel kwargs, "motion_adapter": MotionAdapter kwargs, "first_frame_conditioning": bool,
  "condition_channels_init": "random" | "zeros", and optionally "motion_control_timestep_threshold"}` ->
  `UNetMotionControlModel`), `motion_control_adapter` (`MotionControlAdapter` kwargs), `scheduler`.

Schedulers are diffusers scheduler configs; `"_class_name"` picks the class (default DDIM). A user config is a
preset name, a dict, or a JSON/YAML path; a dict may name a `"preset"` to start from and override any
component's keys (one level deep), may name `"pretrained"` local stage folders to load whole stages from, and a
`"seed"` for the random weights (see `SmokeVideoPipeline.from_preset`).
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass
from typing import Any

import yaml


@dataclass(frozen=True)
class Stage:
    """One stage of `SmokeVideoPipeline`: its stage pipeline's component names and their prefix in the combined one."""

    prefix: str  # combined-pipeline name = prefix + stage-pipeline name (Kandinsky's combined pipelines do the same)
    keys: tuple[str, ...]  # the stage pipeline's components, its `__init__` keywords in order

    @property
    def component_keys(self) -> tuple[str, ...]:
        """The stage's component names in `SmokeVideoPipeline`."""
        return tuple(self.prefix + key for key in self.keys)


_LDM_KEYS = ("cond_vae", "vae", "unet", "scheduler")  # SketchConditionedLDMPipeline
_FIRST_FRAME_KEYS = ("cond_vae", "vae", "text_encoder", "tokenizer", "unet", "scheduler")  # + the prompt
STAGES: dict[str, Stage] = {
    "stream": Stage("psi_", _LDM_KEYS),  # SketchToStreamPipeline: sketch -> ψ
    "first_frame": Stage("frame_", _FIRST_FRAME_KEYS),  # SketchToFirstFramePipeline: masked sketch + prompt
    "video": Stage("", ("vae", "text_encoder", "tokenizer", "unet", "motion_control_adapter", "scheduler")),
}
COMPONENT_KEYS: tuple[str, ...] = tuple(key for stage in STAGES.values() for key in stage.component_keys)
META_KEYS = ("preset", "pretrained", "seed")

# AnimateDiff's DDIM settings on SD1.5's training schedule; "linspace" spacing starts near t = 999, above the
# motion-control threshold. Every stage of the presets samples with them (the cpu first frame: DDPM on them); `from_sd15` applies the last four to
# a real SD1.5 scheduler config.
SD_BETAS = {"beta_start": 0.00085, "beta_end": 0.012}
ANIMATEDIFF_DDIM_SETTINGS = {
    "beta_schedule": "linear",
    "clip_sample": False,
    "timestep_spacing": "linspace",
    "steps_offset": 1,
}
CONDITION_CHANNELS_INIT = ("random", "zeros")


def animatediff_ddim() -> dict:
    """The scheduler entry of every preset stage: DDIM with AnimateDiff's settings."""
    return {"_class_name": "DDIMScheduler", **SD_BETAS, **ANIMATEDIFF_DDIM_SETTINGS}


def ancestral_ddpm() -> dict:
    """DDPM's ancestral sampler (fresh noise at every step) on the same schedule and timestep spacing."""
    return {"_class_name": "DDPMScheduler", **SD_BETAS, **ANIMATEDIFF_DDIM_SETTINGS}


def _vae(in_channels: int, block_out_channels: list[int], norm_num_groups: int, sample_size: int) -> dict:
    """`AutoencoderKL` kwargs: one encoder/decoder block per channel entry, 4 latent channels (SD's layout)."""
    n = len(block_out_channels)
    return {
        "in_channels": in_channels,
        "out_channels": in_channels,
        "down_block_types": ["DownEncoderBlock2D"] * n,
        "up_block_types": ["UpDecoderBlock2D"] * n,
        "block_out_channels": list(block_out_channels),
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
        "block_out_channels": list(block_out_channels),
        "down_block_types": ["DownBlock2D"] + ["AttnDownBlock2D"] * (n - 1),
        "up_block_types": ["AttnUpBlock2D"] * (n - 1) + ["UpBlock2D"],
        "layers_per_block": layers,
        "attention_head_dim": heads,
        "norm_num_groups": norm_num_groups,
    }


def _sketch_ldm(vae: dict, unet: dict, target_channels: int) -> tuple[dict, dict, dict, dict]:
    """(cond_vae, vae, unet, scheduler) of a sketch-conditioned LDM stage: 1-channel condition, `target_channels` out."""
    return _vae(1, **vae), _vae(target_channels, **vae), copy.deepcopy(unet), animatediff_ddim()


def _first_frame_ldm(vae: dict, unet: dict, text_encoder: dict) -> tuple[dict, ...]:
    """The first-frame stage: a sketch LDM whose U-Net also takes the prompt (its own CLIP, pooled + projected)."""
    cond_vae, frame_vae, frame_unet, scheduler = _sketch_ldm(vae, unet, 3)
    text_encoder = {**copy.deepcopy(text_encoder), "projection_dim": None}  # None = the U-Net's time-embedding width
    return cond_vae, frame_vae, text_encoder, {"model_max_length": 77}, _prompt_unet(frame_unet), scheduler


def _prompt_unet(unet: dict) -> dict:
    """`UNet2DModel` kwargs that add a given embedding (the projected pooled prompt) to the time embedding."""
    return {**copy.deepcopy(unet), "class_embed_type": "identity"}


def _stage_entries(stage: str, values: tuple) -> dict:
    return dict(zip(STAGES[stage].component_keys, values))


def _with_psi_scale(entries: dict) -> dict:
    entries["psi_vae"] = {**entries["psi_vae"], "psi_scale": 1.0}  # physical |ψ| that maps to 1 (set by training)
    return entries


def tiny_config() -> dict:
    """Tiny random components (64x64 frames, 8x8 latents) for tests and CPU smoke runs."""
    vae = {"block_out_channels": [8, 8, 8, 8], "norm_num_groups": 2, "sample_size": 64}  # scale factor 8, like SD
    ldm_unet = _ldm_unet([8, 16], 2, 8, 1, 4)
    unet2d_channels = [16, 32]
    text_encoder = {
        "vocab_size": None,  # the offline tokenizer's size
        "hidden_size": 32,  # = the U-Net's cross_attention_dim
        "intermediate_size": 37,
        "num_hidden_layers": 2,
        "num_attention_heads": 4,
        "max_position_embeddings": 77,
        "layer_norm_eps": 1e-5,
    }
    return {
        **_with_psi_scale(_stage_entries("stream", _sketch_ldm(vae, ldm_unet, 1))),
        **_stage_entries("first_frame", _first_frame_ldm(vae, ldm_unet, text_encoder)),
        "vae": _vae(3, **vae),
        "text_encoder": text_encoder,
        "tokenizer": {"model_max_length": 77},
        "unet": {
            "unet2d": {
                "sample_size": 8,
                "in_channels": 4,
                "out_channels": 4,
                "down_block_types": ["CrossAttnDownBlock2D", "DownBlock2D"],
                "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D"],
                "block_out_channels": unet2d_channels,
                "layers_per_block": 2,
                "cross_attention_dim": 32,
                "attention_head_dim": 2,
                "norm_num_groups": 2,
            },
            "motion_adapter": {
                "block_out_channels": unet2d_channels,
                "motion_layers_per_block": 2,
                "motion_norm_num_groups": 2,
                "motion_num_attention_heads": 2,
                "motion_max_seq_length": 32,
                "use_motion_mid_block": True,
            },
            "first_frame_conditioning": True,
            "condition_channels_init": "random",  # random weights everywhere (zeros: starts as plain AnimateDiff)
        },
        "motion_control_adapter": {
            "in_channels": 3,
            "channels": unet2d_channels,
            "num_res_blocks": 1,
            "downscale_factor": 8,
        },
        "scheduler": animatediff_ddim(),
    }


def sd15_config() -> dict:
    """Stable Diffusion 1.5-sized architecture (random weights): SD VAE, CLIP ViT-L/14 text encoder, SD U-Net."""
    vae = {"block_out_channels": [128, 256, 512, 512], "norm_num_groups": 32, "sample_size": 384}
    ldm_unet = _ldm_unet([224, 448, 672, 896], 32, 48, 2, 32)
    unet2d_channels = [320, 640, 1280, 1280]
    text_encoder = {  # CLIP ViT-L/14's text tower
        "vocab_size": 49408,
        "hidden_size": 768,
        "intermediate_size": 3072,
        "num_hidden_layers": 12,
        "num_attention_heads": 12,
        "max_position_embeddings": 77,
        "hidden_act": "quick_gelu",
        "projection_dim": 768,
    }
    return {
        **_with_psi_scale(_stage_entries("stream", _sketch_ldm(vae, ldm_unet, 1))),
        **_stage_entries("first_frame", _first_frame_ldm(vae, ldm_unet, text_encoder)),  # SD-sized CLIP, random
        "vae": _vae(3, **{**vae, "sample_size": 512}),
        "text_encoder": text_encoder,
        "tokenizer": {"model_max_length": 77},
        "unet": {
            "unet2d": {  # Stable Diffusion 1.5's UNet2DConditionModel (architecture only)
                "sample_size": 64,
                "in_channels": 4,
                "out_channels": 4,
                "down_block_types": ["CrossAttnDownBlock2D"] * 3 + ["DownBlock2D"],
                "up_block_types": ["UpBlock2D"] + ["CrossAttnUpBlock2D"] * 3,
                "block_out_channels": unet2d_channels,
                "layers_per_block": 2,
                "cross_attention_dim": 768,
                "attention_head_dim": 8,
                "norm_num_groups": 32,
            },
            "motion_adapter": {  # AnimateDiff v1.5-v2
                "block_out_channels": unet2d_channels,
                "motion_layers_per_block": 2,
                "motion_norm_num_groups": 32,
                "motion_num_attention_heads": 8,
                "motion_max_seq_length": 32,
                "use_motion_mid_block": True,
            },
            "first_frame_conditioning": True,
            "condition_channels_init": "random",
        },
        "motion_control_adapter": {
            "in_channels": 3,
            "channels": unet2d_channels,
            "num_res_blocks": 2,
            "downscale_factor": 8,
        },
        "scheduler": animatediff_ddim(),
    }


def cpu_config() -> dict:
    """The shipped model's architecture (train/recipes/cpu.yaml): `tiny` widened where the CPU budget allows.

    - frame autoencoders wider (they bound the frame PSNR); the video U-Net keeps tiny's width (16-frame clips in
      the CPU budget);
    - the first-frame stage on a 4x latent (16x16x4 at 64², the video's is 8x): thin first-frame smoke keeps its
      colour through the round trip; its masked-sketch autoencoder matches (the LDM concatenates both latents) and
      its U-Net has a third level (down to 4x4), FiLM prompt conditioning (`resnet_time_scale_shift=
      "scale_shift"`: a colour is a gain on the smoke's density) and DDPM's ancestral sampler;
    - the sketch -> ψ stage on a 4x latent as well (sketch and ψ autoencoders [8, 8, 8], U-Net [32, 64, 64]),
      which keeps the small loops that mark vortex cores.

    The measurements behind each choice are in BENCHMARKS.md ("Training", "Trained model").
    """
    config = tiny_config()
    config["frame_cond_vae"] = _vae(1, [8, 8, 8], 2, 64)
    config["frame_vae"] = _vae(3, [16, 16, 16], 4, 64)
    # The video stage works on the first frame's 4x latent (16x16x4): its autoencoder is the first-frame stage's
    # (frame 0 of a video is then exactly the first frame's latent), its U-Net one resnet per level.
    config["vae"] = _vae(3, [16, 16, 16], 4, 64)
    config["unet"]["unet2d"].update(sample_size=16, layers_per_block=1)
    config["unet"]["motion_adapter"].update(motion_layers_per_block=1)
    config["motion_control_adapter"]["downscale_factor"] = 4
    config["psi_cond_vae"] = _vae(1, [8, 8, 8], 2, 64)  # the sketch -> ψ stage on a 4x latent too (16x16x4)
    config["psi_vae"] = {**_vae(1, [8, 8, 8], 2, 64), "psi_scale": 1.0}
    config["psi_unet"] = _ldm_unet([32, 64, 64], 8, 16, 1, 8)  # a third level, so that it still reaches 4x4
    config["frame_unet"] = {
        **_prompt_unet(_ldm_unet([16, 32, 64], 8, 16, 1, 8)),
        "resnet_time_scale_shift": "scale_shift",
    }
    config["frame_scheduler"] = ancestral_ddpm()
    config["unet"]["condition_channels_init"] = "zeros"  # PIA: start as the plain video model
    return config


PRESETS = {"tiny": tiny_config, "cpu": cpu_config, "sd15": sd15_config}


def _read_config_file(path: str | os.PathLike) -> dict:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"config: expected a preset name {sorted(PRESETS)}, a dict or a JSON/YAML file, got {path!r}")
    if not path.endswith((".yaml", ".yml", ".json")):
        raise ValueError(f"config: expected a .json, .yaml or .yml file, got {path!r}")
    try:
        with open(path, encoding="utf-8") as f:
            loaded = yaml.safe_load(f) if path.endswith((".yaml", ".yml")) else json.load(f)
    except (yaml.YAMLError, json.JSONDecodeError, UnicodeDecodeError) as err:
        reason = " ".join(str(err).split())
        raise ValueError(
            f"config: expected valid {'YAML' if path.endswith(('.yaml', '.yml')) else 'JSON'} in {path!r}, got {reason}"
        ) from None
    if not isinstance(loaded, dict):
        raise ValueError(f"config: expected a mapping at the top of {path!r}, got {type(loaded).__name__}")
    return loaded


def resolve_config(config: str | os.PathLike | dict) -> dict:
    """Preset name / dict / JSON-YAML path -> a full config: `"preset"`, every component, `"pretrained"` if given.

    The result resolves to itself again, so it can be stored (a pipeline records it) and rebuilt from.
    """
    if isinstance(config, str) and config in PRESETS:
        return {"preset": config, **copy.deepcopy(PRESETS[config]())}
    if isinstance(config, (str, os.PathLike)):
        config = _read_config_file(config)
    if not isinstance(config, dict):
        raise ValueError(f"config: expected a preset name, a dict or a path, got {type(config).__name__}")
    config = copy.deepcopy(dict(config))
    unknown = sorted(set(config) - set(COMPONENT_KEYS) - set(META_KEYS))
    if unknown:
        raise ValueError(f"config: expected keys from {list(COMPONENT_KEYS) + list(META_KEYS)}, got unknown {unknown}")
    preset = config.pop("preset", "tiny")
    if preset not in PRESETS:
        raise ValueError(f"config['preset']: expected one of {sorted(PRESETS)}, got {preset!r}")
    resolved = {"preset": preset, **copy.deepcopy(PRESETS[preset]())}
    pretrained = config.pop("pretrained", None) or {}
    if not isinstance(pretrained, dict):
        raise ValueError(f"config['pretrained']: expected a dict of stage -> folder, got {type(pretrained).__name__}")
    bad_stages = sorted(set(pretrained) - set(STAGES))
    if bad_stages:
        raise ValueError(f"config['pretrained']: expected stages from {list(STAGES)}, got {bad_stages}")
    seed = config.pop("seed", None)
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        raise ValueError(f"config['seed']: expected an integer >= 0, got {seed!r}")
    for key, override in config.items():
        if not isinstance(override, dict):
            raise ValueError(f"config[{key!r}]: expected a dict of keyword arguments, got {type(override).__name__}")
        resolved[key].update(override)
    init = resolved["unet"].get("condition_channels_init", "random")
    if init not in CONDITION_CHANNELS_INIT:
        raise ValueError(
            f"config['unet']['condition_channels_init']: expected one of {CONDITION_CHANNELS_INIT}, got {init!r}"
        )
    if pretrained:
        resolved["pretrained"] = dict(pretrained)
    if seed is not None:
        resolved["seed"] = seed
    return resolved


def stage_config(stage: str, config: dict) -> dict[str, Any]:
    """A resolved config's entries of one stage, under the stage pipeline's names (e.g. `psi_vae` -> `vae`)."""
    if stage not in STAGES:
        raise ValueError(f"stage: expected one of {list(STAGES)}, got {stage!r}")
    spec = STAGES[stage]
    return {key: config[spec.prefix + key] for key in spec.keys}
