"""The video U-Net: AnimateDiff's `UNetMotionModel` + MotionCtrl's OMCM fusion + PIA-style first-frame conditioning.

Method: dissertation §7.1.3 (eq. 7.1): ε_θ(z_t, t, E_text(y), E(s), τ_omcm(ψ)).

* Motion control (MotionCtrl, Wang et al. 2024): feature map `i` of `MotionControlAdapter` is added to the
  hidden states of down block `i` after its last (resnet, attention, motion-module) layer and before its
  downsampler, so the skip connection of that layer carries it too. This is done by a forward hook on the last
  motion module of each down block (per instance, registered in `__init__`), which adds the residual that this
  model's `forward` stages for the duration of one call; no diffusers code is copied or patched. The residual
  is `motion_scale * feature`, applied only to samples whose timestep is `>= motion_control_timestep_threshold`
  (MotionCtrl: 700 of 1000); below it the model is exactly the base `UNetMotionModel`. The staged residuals make
  one instance non-reentrant: a second forward that starts while one is running (another thread, or a call from
  inside a hook) raises `RuntimeError` instead of mixing residuals; use one model copy per thread. The hook is on
  the motion module, which diffusers does not gradient-checkpoint (only resnets), and it is registered by
  `__init__`, so `from_pretrained`, `copy.deepcopy`, `enable_forward_chunking` and gradient checkpointing keep
  it (tests/models/test_motion_control_unet.py); `torch.compile(model, fullgraph=True)` traces it (checked by hand
  with the "aot_eager" backend: outputs equal eager's; too slow for a unit test).
* First-frame conditioning, PIA-style (Zhang et al. 2024): the U-Net input is the noisy latent `(B, C, F, h, w)`
  concatenated along channels with a mask channel (1 on frame 0, 0 elsewhere) and the clean first-frame latent
  repeated on every frame: `in_channels = 2 * out_channels + 1`, the layout of PIA's 9-channel `conv_in`, so a
  PIA motion adapter plugs in as is. `from_unet2d` widens an image U-Net's `conv_in` with zero-initialised new
  input channels, so the converted model starts as the plain AnimateDiff model. Unlike PIA, whose mask channel holds
  decaying per-frame affinity coefficients, ours is 1 on frame 0 and 0 on every other frame: a PIA `conv_in` has the
  right shape but PIA's weights do not plug in with their trained meaning.
* Options that depart from MotionCtrl, off by default: `motion_control_mid_block=True` also adds the last OMCM
  feature to the mid block's output (a calibration run found it, together with a 10x adapter learning
  rate, moving the motion-control gain from 0.99 to 0.91 on tiny data; measure it before relying on it).
* Training starts: `zero_init_motion_modules` zeroes the output projection of every AnimateDiff temporal
  transformer (AnimateDiff's `zero_initialize`), so new motion modules start as the identity; `from_unet2d`
  zeroes the first-frame channels (PIA). Training objectives live in `smoke_video.train`, not here.
"""

from __future__ import annotations

import contextlib
import functools
import logging
from typing import Any

import torch
from accelerate import init_empty_weights
from diffusers import ModelMixin  # noqa: F401 (diffusers' pipeline loader looks ModelMixin up in this module)
from diffusers.configuration_utils import register_to_config
from diffusers.models import MotionAdapter, UNet2DConditionModel
from diffusers.models.unets.unet_motion_model import AnimateDiffTransformer3D, UNetMotionModel, UNetMotionOutput


# MotionCtrl's threshold (of 1000 training steps): the OMCM features apply for t >= it at inference, and training
# biases its timesteps toward [it, 1000).
MOTION_CONTROL_TIMESTEP_THRESHOLD = 700
FIRST_FRAME_GUIDES = (
    "static",
    "advected",
    "physics",
)  # what the first-frame channels hold for frames f > 0 (see the class)
DEFAULT_NUM_INFERENCE_STEPS = 25  # a video U-Net that records no sampling_num_inference_steps
MAX_RESIDUAL_SCALE = 2.0  # of the sampled residual to the guide: 0 = the guide, 1 = as sampled


def check_residual_scale(value: Any, name: str = "residual_scale") -> None:
    """A multiplier of the sampled residual to the guide: a finite number in [0, MAX_RESIDUAL_SCALE]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= MAX_RESIDUAL_SCALE:
        raise ValueError(f"{name}: expected a number in [0, {MAX_RESIDUAL_SCALE}], got {value!r}")


class _EmptyFp32ListFilter(logging.Filter):
    """Drops diffusers' "modules ... that should be kept in float32: []" warning: `ModelMixin.to` warns on every
    dtype cast, even when the list is empty (diffusers 0.43), and upstream `from_unet2d` casts once."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "should be kept in float32: []." not in record.getMessage()


@contextlib.contextmanager
def _no_empty_fp32_warning():
    logger = logging.getLogger("diffusers.models.modeling_utils")
    quiet = _EmptyFp32ListFilter()
    logger.addFilter(quiet)
    try:
        yield
    finally:
        logger.removeFilter(quiet)


class UNetMotionControlModel(UNetMotionModel):
    r"""`UNetMotionModel` with OMCM feature injection before each downsampler and first-frame input channels.

    Every `UNetMotionModel` argument keeps its meaning; see the module docstring for the method. Extra args:

    Args:
        first_frame_conditioning (`bool`, defaults to `True`): concatenate [mask, first-frame latent] to the noisy
            latent; then `in_channels` must be `2 * out_channels + 1`.
        motion_control_timestep_threshold (`int`, defaults to 700): OMCM features are added only for timesteps
            `t >= threshold`; `forward` can override it per call.
        motion_control_mid_block (`bool`, defaults to `False`): also add the last OMCM feature to the mid block's
            output (departs from MotionCtrl; the last down block has no downsampler, so the sizes agree). Read at
            every forward, so `register_to_config(motion_control_mid_block=...)` switches it on a loaded model.
        noise_correlation (`float`, defaults to 0): the frame correlation of the noise the model was trained with
            (PYoCo's mixed noise prior, `pipelines.latents.mixed_video_noise`); the video pipeline samples its
            initial noise with it unless told otherwise. Not used by `forward`.
        sampling_noise_correlation (`float`, *optional*): the frame correlation the video pipeline samples its
            initial noise with by default, when it differs from the training value (measured per set of weights:
            the shipped model trains at 0.9 and flickers least, following ψ best, sampled at 0.995; BENCHMARKS.md).
            `None`: `noise_correlation`. Not used by `forward`.
        first_frame_guide (`str`, defaults to `"static"`): what the first-frame channels hold for frame f > 0:
            "static" = the first frame's latent (PIA); "advected" = the latent of the first frame carried f frames
            along ψ's flow (`smoke_video.psi_advection`), which the pipelines compute from ψ; "physics" = the latent
            of the first frame's smoke simulated f frames under ψ guidance and buoyancy (`sim.video_guide`, with the
            settings `physics_guide`). `forward` takes either layout of `first_frame_latents`; this records what
            the model was trained with.
        guide_frames_per_unit (`float`, defaults to 1): video pixels per frame per unit of ψ's flow, for the
            advected guide (measured on the training clips).
        physics_guide (`dict`, *optional*): the physics guide's settings (`sim.video_guide.PhysicsGuideSettings`
            fields), used when `first_frame_guide="physics"`; `None`: that class's defaults.
        noise_warp (`bool`, defaults to `False`): the shared part of the mixed noise prior moves along ψ's flow
            from frame to frame (`pipelines.latents.warped_video_noise`) in training and, by default, in sampling.
        sampling_strength (`float`, *optional*): how far the video pipeline noises the guide it starts from by
            default (SDEdit; 1 = start from pure noise, the guide only in the first-frame channels). `None`: 1.
        guide_residual (`bool`, defaults to `False`): the video pipeline's default for decoding only what
            sampling changed on top of the guide's own frames (at strength 0: the guide itself).
        residual_to_guide (`bool`, defaults to `False`): what the model denoises. `False`: the video's latents z.
            `True`: their residual to the guide's latents, z - z_guide (zero at frame 0, where the guide is the
            first frame), so that "the guide, unchanged" is the zero sample and sampling adds only what the model
            learned the guide gets wrong (residual video diffusion, cf. Yang et al. 2022); the pipeline adds the
            guide's latents back after the last step. Needs a guide ("advected" or "physics") or the static one.
        sampling_num_inference_steps (`int`, *optional*): the video pipeline's default number of denoising steps
            (1 with `sampling_strength` 1 and a trailing schedule: an x0 model's one-step mean). `None`: 25.
        sampling_residual_scale (`float`, *optional*): for a `residual_to_guide` model, the video pipeline's default
            multiplier of the sampled residual before the guide's latents are added back (`residual_scale`: 1 = as
            sampled, 0 = the guide; below 1 shrinks the learned correction toward the guide). `None`: 1.
    """

    # Signature copied from diffusers.models.unets.unet_motion_model.UNetMotionModel.__init__, plus the
    # motion-control arguments at the end (ConfigMixin needs every key explicit to save and reload it).
    @register_to_config
    def __init__(
        self,
        sample_size: int | None = None,
        in_channels: int = 9,
        out_channels: int = 4,
        down_block_types: tuple[str, ...] = (
            "CrossAttnDownBlockMotion",
            "CrossAttnDownBlockMotion",
            "CrossAttnDownBlockMotion",
            "DownBlockMotion",
        ),
        up_block_types: tuple[str, ...] = (
            "UpBlockMotion",
            "CrossAttnUpBlockMotion",
            "CrossAttnUpBlockMotion",
            "CrossAttnUpBlockMotion",
        ),
        block_out_channels: tuple[int, ...] = (320, 640, 1280, 1280),
        layers_per_block: int | tuple[int] = 2,
        downsample_padding: int = 1,
        mid_block_scale_factor: float = 1,
        act_fn: str = "silu",
        norm_num_groups: int = 32,
        norm_eps: float = 1e-5,
        cross_attention_dim: int = 1280,
        transformer_layers_per_block: int | tuple[int] | tuple[tuple] = 1,
        reverse_transformer_layers_per_block: int | tuple[int] | tuple[tuple] | None = None,
        temporal_transformer_layers_per_block: int | tuple[int] | tuple[tuple] = 1,
        reverse_temporal_transformer_layers_per_block: int | tuple[int] | tuple[tuple] | None = None,
        transformer_layers_per_mid_block: int | tuple[int] | None = None,
        temporal_transformer_layers_per_mid_block: int | tuple[int] | None = 1,
        use_linear_projection: bool = False,
        num_attention_heads: int | tuple[int, ...] = 8,
        motion_max_seq_length: int = 32,
        motion_num_attention_heads: int | tuple[int, ...] = 8,
        reverse_motion_num_attention_heads: int | tuple[int, ...] | tuple[tuple[int, ...], ...] | None = None,
        use_motion_mid_block: bool = True,
        mid_block_layers: int = 1,
        encoder_hid_dim: int | None = None,
        encoder_hid_dim_type: str | None = None,
        addition_embed_type: str | None = None,
        addition_time_embed_dim: int | None = None,
        projection_class_embeddings_input_dim: int | None = None,
        time_cond_proj_dim: int | None = None,
        first_frame_conditioning: bool = True,
        motion_control_timestep_threshold: int = MOTION_CONTROL_TIMESTEP_THRESHOLD,
        motion_control_mid_block: bool = False,
        noise_correlation: float = 0.0,
        first_frame_guide: str = "static",
        guide_frames_per_unit: float = 1.0,
        sampling_noise_correlation: float | None = None,
        physics_guide: dict | None = None,
        noise_warp: bool = False,
        sampling_strength: float | None = None,
        guide_residual: bool = False,
        residual_to_guide: bool = False,
        sampling_residual_scale: float | None = None,
        sampling_num_inference_steps: int | None = None,
    ):
        if not 0.0 <= noise_correlation < 1.0:
            raise ValueError(f"noise_correlation: expected a value in [0, 1), got {noise_correlation}")
        if sampling_noise_correlation is not None and not 0.0 <= sampling_noise_correlation < 1.0:
            raise ValueError(
                f"sampling_noise_correlation: expected a value in [0, 1) or None, got {sampling_noise_correlation}"
            )
        if first_frame_guide not in FIRST_FRAME_GUIDES:
            raise ValueError(f"first_frame_guide: expected one of {FIRST_FRAME_GUIDES}, got {first_frame_guide!r}")
        if physics_guide is not None and not isinstance(physics_guide, dict):
            raise ValueError(f"physics_guide: expected a dict of settings or None, got {type(physics_guide).__name__}")
        for name, value in (
            ("noise_warp", noise_warp),
            ("guide_residual", guide_residual),
            ("residual_to_guide", residual_to_guide),
        ):
            if not isinstance(value, bool):
                raise ValueError(f"{name}: expected a bool, got {value!r}")
        if sampling_strength is not None and not (
            isinstance(sampling_strength, (int, float)) and 0.0 <= sampling_strength <= 1.0
        ):
            raise ValueError(f"sampling_strength: expected a number in [0, 1] or None, got {sampling_strength!r}")
        if sampling_num_inference_steps is not None and (
            isinstance(sampling_num_inference_steps, bool)
            or not isinstance(sampling_num_inference_steps, int)
            or not 1 <= sampling_num_inference_steps <= 1000
        ):
            raise ValueError(
                f"sampling_num_inference_steps: expected an integer in [1, 1000] or None, got "
                f"{sampling_num_inference_steps!r}"
            )
        if sampling_residual_scale is not None:
            check_residual_scale(sampling_residual_scale, "sampling_residual_scale")
            if not residual_to_guide:
                raise ValueError(
                    f"sampling_residual_scale: expected None for a U-Net with residual_to_guide=False (it scales the "
                    f"residual to the guide such a U-Net samples), got {sampling_residual_scale!r}"
                )
        expected_in = 2 * out_channels + 1 if first_frame_conditioning else out_channels
        if in_channels != expected_in:
            raise ValueError(
                f"UNetMotionControlModel: expected in_channels={expected_in} for out_channels={out_channels} and "
                f"first_frame_conditioning={first_frame_conditioning}, got {in_channels}"
            )
        super().__init__(
            sample_size=sample_size,
            in_channels=in_channels,
            out_channels=out_channels,
            down_block_types=down_block_types,
            up_block_types=up_block_types,
            block_out_channels=block_out_channels,
            layers_per_block=layers_per_block,
            downsample_padding=downsample_padding,
            mid_block_scale_factor=mid_block_scale_factor,
            act_fn=act_fn,
            norm_num_groups=norm_num_groups,
            norm_eps=norm_eps,
            cross_attention_dim=cross_attention_dim,
            transformer_layers_per_block=transformer_layers_per_block,
            reverse_transformer_layers_per_block=reverse_transformer_layers_per_block,
            temporal_transformer_layers_per_block=temporal_transformer_layers_per_block,
            reverse_temporal_transformer_layers_per_block=reverse_temporal_transformer_layers_per_block,
            transformer_layers_per_mid_block=transformer_layers_per_mid_block,
            temporal_transformer_layers_per_mid_block=temporal_transformer_layers_per_mid_block,
            use_linear_projection=use_linear_projection,
            num_attention_heads=num_attention_heads,
            motion_max_seq_length=motion_max_seq_length,
            motion_num_attention_heads=motion_num_attention_heads,
            reverse_motion_num_attention_heads=reverse_motion_num_attention_heads,
            use_motion_mid_block=use_motion_mid_block,
            mid_block_layers=mid_block_layers,
            encoder_hid_dim=encoder_hid_dim,
            encoder_hid_dim_type=encoder_hid_dim_type,
            addition_embed_type=addition_embed_type,
            addition_time_embed_dim=addition_time_embed_dim,
            projection_class_embeddings_input_dim=projection_class_embeddings_input_dim,
            time_cond_proj_dim=time_cond_proj_dim,
        )
        # Residuals staged by `forward` for its own duration, one entry per down block (None = nothing to add);
        # the list itself is None outside `forward`.
        self._motion_control_residuals: list[torch.Tensor | None] | None = None
        for index, down_block in enumerate(self.down_blocks):
            down_block.motion_modules[-1].register_forward_hook(functools.partial(self._add_residual_hook, index))
        self.mid_block.register_forward_hook(self._add_mid_block_residual_hook)

    def _add_residual_hook(
        self, index: int, module: torch.nn.Module, args: tuple, output: torch.Tensor
    ) -> torch.Tensor | None:
        """MotionCtrl fusion: h <- h + r_i on the last motion module's output, i.e. before down block i's downsampler."""
        if self._motion_control_residuals is None or self._motion_control_residuals[index] is None:
            return None
        return output + self._motion_control_residuals[index]

    def _add_mid_block_residual_hook(
        self, module: torch.nn.Module, args: tuple, output: torch.Tensor
    ) -> torch.Tensor | None:
        """Optional mid-block fusion (config `motion_control_mid_block`): h <- mid_block(h) + r_last."""
        if not self.config.motion_control_mid_block or self._motion_control_residuals is None:
            return None
        residual = self._motion_control_residuals[-1]
        return None if residual is None else output + residual

    @classmethod
    def from_unet2d(
        cls,
        unet: UNet2DConditionModel,
        motion_adapter: MotionAdapter | None = None,
        load_weights: bool = True,
        first_frame_conditioning: bool = True,
        motion_control_timestep_threshold: int = MOTION_CONTROL_TIMESTEP_THRESHOLD,
        motion_control_mid_block: bool = False,
    ) -> "UNetMotionControlModel":
        """Compose image U-Net + AnimateDiff motion modules (upstream `from_unet2d`), then widen `conv_in` with zeros.

        With `load_weights=False` only the composed config is used: the upstream model is built on the meta
        device (no memory), and the returned model has fresh random weights.
        """
        with _no_empty_fp32_warning():
            if load_weights:
                base = UNetMotionModel.from_unet2d(unet, motion_adapter, load_weights=True)
            else:
                with init_empty_weights():
                    base = UNetMotionModel.from_unet2d(unet, motion_adapter, load_weights=False)
        latent_channels = base.config.out_channels
        target_in = 2 * latent_channels + 1 if first_frame_conditioning else latent_channels
        config = {k: v for k, v in base.config.items() if not k.startswith("_")}
        config.update(
            in_channels=target_in,
            first_frame_conditioning=first_frame_conditioning,
            motion_control_timestep_threshold=motion_control_timestep_threshold,
            motion_control_mid_block=motion_control_mid_block,
        )
        model = cls.from_config(config)
        if not load_weights:
            return model
        state = base.state_dict()
        weight = state["conv_in.weight"]  # (C_out, C_in_base, 3, 3)
        if weight.shape[1] < target_in:  # plain SD/AnimateDiff conv_in: new condition channels start at zero
            extra = weight.new_zeros(weight.shape[0], target_in - weight.shape[1], *weight.shape[2:])
            state["conv_in.weight"] = torch.cat([weight, extra], dim=1)  # (C_out, target_in, 3, 3)
        elif weight.shape[1] > target_in:  # e.g. a PIA adapter without first-frame conditioning: keep latents only
            state["conv_in.weight"] = weight[:, :target_in]
        model.load_state_dict(state)
        if model.dtype == unet.dtype:
            return model
        with _no_empty_fp32_warning():
            return model.to(unet.dtype)

    def freeze_for_motion_control_training(
        self, train_motion_modules: bool = False, train_conv_in: bool = True
    ) -> list[torch.nn.Parameter]:
        """MotionCtrl's recipe: freeze the base; return the U-Net parameters left trainable.

        The OMCM (`MotionControlAdapter`) is a separate model and trains entirely; add its parameters to the optimiser.
        `conv_in` trains by default because it holds the first-frame condition channels (zero at conversion);
        AnimateDiff's motion modules stay frozen unless `train_motion_modules`.
        """
        self.requires_grad_(False)
        if train_motion_modules:
            self.freeze_unet2d_params()  # upstream: freezes all, unfreezes motion modules
        if train_conv_in:
            self.conv_in.requires_grad_(True)
        return [p for p in self.parameters() if p.requires_grad]

    def _stage_residuals(
        self,
        features: list[torch.Tensor] | None,
        timesteps: torch.Tensor,
        batch: int,
        num_frames: int,
        latent_hw: tuple[int, int],
        motion_scale: float,
        threshold: int,
    ) -> list[torch.Tensor | None] | None:
        """Check OMCM features against the down blocks and gate them by timestep: r_i = s * 1[t >= τ] * f_i."""
        if features is None or motion_scale == 0:
            return None
        channels = self.config.block_out_channels
        if len(features) != len(channels):
            raise ValueError(f"motion_control_features: expected {len(channels)} maps, got {len(features)}")
        height, width = latent_hw
        for i, feat in enumerate(features):
            expected = (batch * num_frames, channels[i], height, width)
            if tuple(feat.shape) != expected:
                raise ValueError(f"motion_control_features[{i}]: expected shape {expected}, got {tuple(feat.shape)}")
            height, width = (height + 1) // 2, (width + 1) // 2  # Downsample2D: stride 2, padding 1
        gate = timesteps.reshape(-1).expand(batch) >= threshold  # (B,)
        if not torch.compiler.is_compiling() and not bool(gate.any()):  # eager: skip the adds (compiled: add zeros)
            return None
        weight = motion_scale * gate.to(features[0].dtype).repeat_interleave(num_frames)  # (B * F,)
        return [feat * weight.view(-1, 1, 1, 1) for feat in features]

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | float | int,
        encoder_hidden_states: torch.Tensor,
        first_frame_latents: torch.Tensor | None = None,
        motion_control_features: list[torch.Tensor] | None = None,
        motion_scale: float = 1.0,
        motion_control_timestep_threshold: int | None = None,
        return_dict: bool = True,
        **kwargs,
    ) -> UNetMotionOutput | tuple[torch.Tensor]:
        r"""Predict noise for `sample` `(B, C, F, h, w)` (C = `out_channels`), conditioned on text, first frame and ψ.

        Args:
            first_frame_latents (`torch.Tensor`, *optional*): `(B, C, h, w)` scaled VAE latent of frame 0, repeated
                for every frame, or `(B, C, F, h, w)`: one per frame (the ψ-advected guide, frame 0 = the first
                frame); `None` means "no first frame" (zeros and a zero mask — the unconditional case).
            motion_control_features (`list[torch.Tensor]`, *optional*): `MotionControlAdapter` output, one
                `(B * F, C_i, h_i, w_i)` map per down block; `None` runs without motion control.
            motion_scale (`float`): multiplier of the features.
            motion_control_timestep_threshold (`int`, *optional*): overrides the config's threshold for this call.
            **kwargs: the other `UNetMotionModel.forward` arguments (`timestep_cond`, `cross_attention_kwargs`, ...).
        """
        if sample.ndim != 5 or sample.shape[1] != self.config.out_channels:
            raise ValueError(
                f"sample: expected (B, {self.config.out_channels}, F, h, w) noisy latents, got {tuple(sample.shape)}"
            )
        batch, latent_channels, num_frames, height, width = sample.shape
        if self.config.first_frame_conditioning:
            mask = torch.zeros(batch, 1, num_frames, height, width, device=sample.device, dtype=sample.dtype)
            if first_frame_latents is None:
                condition = sample.new_zeros(batch, latent_channels, num_frames, height, width)
            else:
                static = (batch, latent_channels, height, width)
                per_frame = (batch, latent_channels, num_frames, height, width)
                if tuple(first_frame_latents.shape) not in (static, per_frame):
                    raise ValueError(
                        f"first_frame_latents: expected {static} or {per_frame}, got {tuple(first_frame_latents.shape)}"
                    )
                mask[:, :, 0] = 1.0
                condition = first_frame_latents.to(sample.dtype)
                if condition.ndim == 4:
                    condition = condition.unsqueeze(2).expand(-1, -1, num_frames, -1, -1)
            sample = torch.cat([sample, mask, condition], dim=1)  # (B, 2C + 1, F, h, w), PIA's channel order

        threshold = self.config.motion_control_timestep_threshold
        threshold = threshold if motion_control_timestep_threshold is None else motion_control_timestep_threshold
        timesteps = torch.as_tensor(timestep, device=sample.device)
        residuals = self._stage_residuals(
            motion_control_features, timesteps, batch, num_frames, (height, width), motion_scale, threshold
        )
        if self._motion_control_residuals is not None:  # another call (thread or nested) is inside this model
            raise RuntimeError(
                "UNetMotionControlModel: expected one forward at a time per instance (staged OMCM residuals), got a "
                "re-entrant call; use one model copy per thread"
            )
        self._motion_control_residuals = [None] * len(self.down_blocks) if residuals is None else residuals
        try:
            return super().forward(sample, timestep, encoder_hidden_states, return_dict=return_dict, **kwargs)
        finally:
            self._motion_control_residuals = None


def zero_init_motion_modules(model: torch.nn.Module) -> int:
    """AnimateDiff's `zero_initialize`: zero the output projection of every temporal transformer in `model`.

    Works on a `MotionAdapter` or a `UNetMotionModel`; new motion modules then add nothing (each is a residual
    block around `proj_out`), so the video model starts as the image model applied per frame. Returns the number
    of motion modules zeroed.
    """
    count = 0
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, AnimateDiffTransformer3D):
                module.proj_out.weight.zero_()
                if module.proj_out.bias is not None:
                    module.proj_out.bias.zero_()
                count += 1
    return count


def default_noise_correlation(config: Any) -> float:
    """The frame correlation a video pipeline samples with by default for a U-Net with this `config`:
    `sampling_noise_correlation` when recorded, else the training `noise_correlation` (configs without either: 0)."""
    sampling = getattr(config, "sampling_noise_correlation", None)
    if sampling is not None:
        return float(sampling)
    return float(getattr(config, "noise_correlation", 0.0) or 0.0)
