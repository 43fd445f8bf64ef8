"""Random-weight components from a preset config (`smoke_video.pipelines.presets`): the whole pipeline or one stage.

Built like diffusers' `get_dummy_components`: `torch.manual_seed(seed)` before each model, so one seed gives the
same weights whichever way they are built (`build_components`, `build_stage_components`, `build_video_base`), inside
`torch.random.fork_rng()` so the caller's global RNG state is left as it was. Training scripts build the stage they
train from here; the video stage's base models (`UNet2DConditionModel`, AnimateDiff `MotionAdapter`) come from
`build_video_base`, e.g. for diffusers' `AnimateDiffPipeline` on identical weights (the "AnimateDiff" baseline).
"""

from __future__ import annotations

import os
from typing import Any

import diffusers
import torch
from diffusers import AutoencoderKL, MotionAdapter, UNet2DConditionModel, UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from transformers import CLIPTextConfig, CLIPTextModel, CLIPTextModelWithProjection, CLIPTokenizer

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines.presets import STAGES, resolve_config, stage_config
from smoke_video.text import build_offline_clip_tokenizer


def build_scheduler(config: dict) -> SchedulerMixin:
    """A diffusers scheduler from its config; `_class_name` (default "DDIMScheduler") names the class."""
    config = dict(config)
    name = config.pop("_class_name", "DDIMScheduler")
    cls = getattr(diffusers, name, None) if isinstance(name, str) else None
    if not (isinstance(cls, type) and issubclass(cls, SchedulerMixin)):
        raise ValueError(f"scheduler _class_name: expected a diffusers scheduler class, got {name!r}")
    return cls.from_config(config)


def init_condition_channels(unet: UNetMotionControlModel, mode: str, seed: int = 0) -> None:
    """Initialise the first-frame input channels of `conv_in` (zero after `from_unet2d`).

    "zeros" keeps them at zero, so the model starts as its base (PIA / AnimateDiff practice when fine-tuning);
    "random" gives them Gaussian weights with the std of the latent channels, like every other random weight
    (what the random-weight presets use, so that an untrained preset's first frame visibly reaches the video).
    """
    if mode not in ("random", "zeros"):
        raise ValueError(f"condition_channels_init: expected 'random' or 'zeros', got {mode!r}")
    weight = unet.conv_in.weight  # (C_out, 2C + 1, 3, 3)
    latent = unet.config.out_channels
    with torch.no_grad():
        if mode == "zeros":
            weight[:, latent:] = 0.0
        else:
            generator = torch.Generator(device="cpu").manual_seed(seed)
            noise = torch.randn(weight[:, latent:].shape, generator=generator, dtype=weight.dtype)
            weight[:, latent:] = noise.to(weight.device) * weight[:, :latent].std()


def _seed(config: dict, seed: int | None) -> int:
    return config.get("seed", 0) if seed is None else seed


def _seeded(seed: int, build: Any) -> Any:
    torch.manual_seed(seed)
    return build()


def build_video_base(
    config: str | os.PathLike | dict, seed: int | None = None
) -> tuple[UNet2DConditionModel, MotionAdapter]:
    """The video U-Net's two base models, random: the image U-Net (`unet.unet2d`) and AnimateDiff's `MotionAdapter`."""
    config = resolve_config(config)
    seed, unet_config = _seed(config, seed), config["unet"]
    with torch.random.fork_rng(devices=[]):
        unet2d = _seeded(seed, lambda: UNet2DConditionModel(**unet_config["unet2d"]))
        motion_adapter = _seeded(seed, lambda: MotionAdapter(**unet_config["motion_adapter"]))
    return unet2d, motion_adapter


def build_video_unet(
    config: str | os.PathLike | dict,
    seed: int | None = None,
    unet2d: UNet2DConditionModel | None = None,
    motion_adapter: MotionAdapter | None = None,
) -> UNetMotionControlModel:
    """Image U-Net + motion adapter (given, else `build_video_base`) -> `UNetMotionControlModel`.

    The config's `unet` entry sets `first_frame_conditioning`, the optional `motion_control_timestep_threshold`
    and `condition_channels_init` ("random" or "zeros", see `init_condition_channels`).
    """
    config = resolve_config(config)
    seed, unet_config = _seed(config, seed), dict(config["unet"])
    unet_config.pop("unet2d"), unet_config.pop("motion_adapter")
    init = unet_config.pop("condition_channels_init", "random")
    if unet2d is None or motion_adapter is None:
        base_unet2d, base_adapter = build_video_base(config, seed)
        unet2d = base_unet2d if unet2d is None else unet2d
        motion_adapter = base_adapter if motion_adapter is None else motion_adapter
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        unet = UNetMotionControlModel.from_unet2d(unet2d, motion_adapter, **unet_config)
    init_condition_channels(unet, init, seed)
    return unet


def build_tokenizer(config: str | os.PathLike | dict) -> CLIPTokenizer:
    """The offline CLIP tokenizer of the config's `tokenizer` entry."""
    return build_offline_clip_tokenizer(**resolve_config(config)["tokenizer"])


def _text_encoder_config(text_config: dict, tokenizer: CLIPTokenizer) -> CLIPTextConfig:
    text_config = dict(text_config)
    if text_config.get("vocab_size") is None:
        text_config["vocab_size"] = len(tokenizer)
    if text_config["vocab_size"] < len(tokenizer):
        raise ValueError(
            f"text_encoder.vocab_size: expected >= the tokenizer's {len(tokenizer)} tokens, got {text_config['vocab_size']}"
        )
    text_config.update(  # CLIP pools at the eos token: the ids must be the tokenizer's
        bos_token_id=tokenizer.bos_token_id, eos_token_id=tokenizer.eos_token_id, pad_token_id=tokenizer.pad_token_id
    )
    return CLIPTextConfig(**text_config)


def time_embedding_width(unet_config: dict) -> int:
    """A `UNet2DModel` config's time-embedding width: what its `class_embed_type="identity"` input must have."""
    return unet_config.get("time_embedding_dim") or unet_config["block_out_channels"][0] * 4


# A default-initialised projection gives prompt embeddings of norm ~7 (tiny) to ~10 (cpu) against a time embedding of
# norm ~1: the random prompt drowns the timestep and training first spends itself collapsing it into a constant.
# Scaled down, it starts as a small perturbation (the zero-initialised-adapter practice, but random presets still
# respond to the prompt).
PROMPT_PROJECTION_INIT_SCALE = 0.02


def _frame_text_encoder(config: dict, tokenizer: CLIPTokenizer) -> CLIPTextModelWithProjection:
    """The first-frame stage's CLIP text encoder; `projection_dim` None = the frame U-Net's time-embedding width.

    Its `text_projection` starts at `PROMPT_PROJECTION_INIT_SCALE` x the CLIP initialisation.
    """
    text_config = dict(config["text_encoder"])
    if text_config.get("projection_dim") is None:
        text_config["projection_dim"] = time_embedding_width(config["unet"])
    model = CLIPTextModelWithProjection(_text_encoder_config(text_config, tokenizer))
    with torch.no_grad():
        model.text_projection.weight.mul_(PROMPT_PROJECTION_INIT_SCALE)
    return model


def _ldm_unet(config: dict) -> UNet2DModel:
    """The condition-concatenated U-Net: in = target + condition latent channels, out = target latent channels."""
    kwargs = {
        "in_channels": config["vae"]["latent_channels"] + config["cond_vae"]["latent_channels"],
        "out_channels": config["vae"]["latent_channels"],
        **config["unet"],
    }
    return UNet2DModel(**kwargs)


def build_first_frame_text_encoder(
    config: str | os.PathLike | dict, seed: int | None = None
) -> tuple[CLIPTextModelWithProjection, CLIPTokenizer]:
    """The first-frame stage's text encoder (the random weights `build_stage_components` gives it) and tokenizer."""
    resolved = resolve_config(config)
    entries = stage_config("first_frame", resolved)
    tokenizer = build_offline_clip_tokenizer(**entries["tokenizer"])
    with torch.random.fork_rng(devices=[]):
        text_encoder = _seeded(_seed(resolved, seed), lambda: _frame_text_encoder(entries, tokenizer))
    return text_encoder, tokenizer


def build_stage_components(stage: str, config: str | os.PathLike | dict, seed: int | None = None) -> dict[str, Any]:
    """Random-weight components of one stage, under its stage pipeline's names (the `__init__` keywords).

    stage "stream": `cond_vae`, `vae`, `unet`, `scheduler`; "first_frame": `cond_vae`, `vae`, `text_encoder` (a
    `CLIPTextModelWithProjection`), `tokenizer`, `unet`, `scheduler`; "video": `vae`, `text_encoder`, `tokenizer`,
    `unet` (a `UNetMotionControlModel`), `motion_control_adapter`, `scheduler`.
    """
    resolved = resolve_config(config)
    seed = _seed(resolved, seed)
    entries = stage_config(stage, resolved)
    tokenizer = build_offline_clip_tokenizer(**entries["tokenizer"]) if "tokenizer" in entries else None
    if stage == "video":
        builders = {
            "vae": lambda: AutoencoderKL(**entries["vae"]),
            "text_encoder": lambda: CLIPTextModel(_text_encoder_config(entries["text_encoder"], tokenizer)),
            "unet": lambda: build_video_unet(resolved, seed),
            "motion_control_adapter": lambda: MotionControlAdapter(**entries["motion_control_adapter"]),
        }
    else:
        vae_cls = StreamFunctionAutoencoderKL if stage == "stream" else AutoencoderKL
        builders = {
            "cond_vae": lambda: AutoencoderKL(**entries["cond_vae"]),
            "vae": lambda: vae_cls(**entries["vae"]),
            "unet": lambda: _ldm_unet(entries),
        }
        if stage == "first_frame":
            builders["text_encoder"] = lambda: _frame_text_encoder(entries, tokenizer)
    components: dict[str, Any] = {}
    with torch.random.fork_rng(devices=[]):
        for name, build in builders.items():
            key = STAGES[stage].prefix + name
            try:
                components[name] = _seeded(seed, build)
            except TypeError as err:  # an unknown or mistyped keyword in the user's config
                reason = " ".join(str(err).split())
                raise ValueError(f"config[{key!r}]: expected keyword arguments of its class, got {reason}") from None
            except ValueError as err:  # e.g. block lists of different lengths: say which component
                if str(err).startswith(("config", "text_encoder")):
                    raise
                raise ValueError(f"config[{key!r}]: expected a consistent configuration, got {err}") from None
    if tokenizer is not None:
        components["tokenizer"] = tokenizer
    components["scheduler"] = build_scheduler(entries["scheduler"])
    return {key: components[key] for key in STAGES[stage].keys}


def build_components(config: str | os.PathLike | dict, seed: int | None = None) -> dict[str, Any]:
    """Random-weight components of every stage, under `SmokeVideoPipeline`'s names (`presets.COMPONENT_KEYS`).

    `seed` (default: the config's `"seed"`, else 0) fixes the weights.
    """
    resolved = resolve_config(config)
    seed = _seed(resolved, seed)
    components: dict[str, Any] = {}
    for stage, spec in STAGES.items():
        parts = build_stage_components(stage, resolved, seed)
        components.update({spec.prefix + key: module for key, module in parts.items()})
    return components
