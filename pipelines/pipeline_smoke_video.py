"""Sketch + prompt -> smoke video: the whole system of Dissertation Ch. 7 (Fig. 7.1) in one diffusers pipeline.

sketch -> [sketch->ψ LDM] -> ψ -> rainbow image; sketch -> erase part -> masked sketch -> [masked sketch->first
frame LDM] -> first frame (optional: -> [LoRA style step]); prompt + first frame + ψ (image) -> [video U-Net with
its guide + OMCM] -> frames. The three stages' components are registered flat (prefixes `psi_`, `frame_`, and
the video model's SD names, `presets.STAGES`), like diffusers' combined Kandinsky pipelines; the stage pipelines
are views on them, rebuilt when a component is replaced. The masked sketch (Sec. 7.1.2) is the sketch with a
region erased - in training, the part the smoke has not reached yet in the chosen first frame.
"""

from __future__ import annotations

import copy
import inspect
import os
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import PIL.Image
import torch
from diffusers import AutoencoderKL, DiffusionPipeline, UNet2DModel
from diffusers.image_processor import VaeImageProcessor
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from diffusers.utils import BaseOutput
from transformers import CLIPTextModel, CLIPTextModelWithProjection, CLIPTokenizer

from smoke_video import provenance as prov
from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines import call_checks, presets
from smoke_video.pipelines.components import build_stage_components
from smoke_video.pipelines.pipeline_folder import CustomPipelineFolderMixin
from smoke_video.pipelines.pipeline_motion_control_video import (
    DEFAULT_VIDEO_GUIDANCE_SCALE,
    MotionControlVideoPipeline,
)
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import check_guidance_scale, check_num_inference_steps
from smoke_video.pipelines.pipeline_sketch_to_first_frame import SketchToFirstFramePipeline
from smoke_video.pipelines.pipeline_sketch_to_stream import SketchToStreamPipeline
from smoke_video.pipelines.sketch_input import SketchInput
from smoke_video.pipelines.smoke_video_call import PreparedCall, check_call_inputs, prepare_call
from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.pipelines.style_decoding import decoding_with_style
from smoke_video.pipelines.style_library import StyleLibraryMixin


_STAGE_PIPELINES: dict[str, type[DiffusionPipeline]] = {
    "stream": SketchToStreamPipeline,
    "first_frame": SketchToFirstFramePipeline,
    "video": MotionControlVideoPipeline,
}  # the classes of `presets.STAGES`
_STAGE_OF_COMPONENT = {key: stage for stage, spec in presets.STAGES.items() for key in spec.component_keys}


Images = list[PIL.Image.Image] | np.ndarray | torch.Tensor  # "pil" / "np" / "pt" (and "latent": tensors)


# Progress-bar labels of the three stages of one call (a user's `set_progress_bar_config(desc=...)` wins).
STAGE_LABELS = {"stream": "1/3 sketch -> psi", "first_frame": "2/3 first frame", "video": "3/3 video"}


class RandomWeightsWarning(UserWarning):
    """The pipeline's weights are random (built from a preset): its output shows the mechanics, not smoke."""


# Each trained stage's sampling defaults: the combined pipeline's config entry <- the stage pipeline's config entry.
# A stage loaded from its folder brings them into `model_index.json`; the stage views get them back.
STAGE_SAMPLING_DEFAULTS: dict[str, dict[str, str]] = {
    "stream": {"psi_guidance_scale": "sampling_guidance_scale"},
    "first_frame": {
        "first_frame_guidance_scale": "sampling_guidance_scale",
        "first_frame_num_inference_steps": "sampling_num_inference_steps",
    },
    "video": {"video_guidance_scale": "sampling_guidance_scale"},
}


def stage_sampling_settings(stage: str, stage_pipe: DiffusionPipeline) -> dict[str, Any]:
    """The combined pipeline's config entries for a (trained) stage's recorded sampling defaults."""
    return {combined: stage_pipe.config[own] for combined, own in STAGE_SAMPLING_DEFAULTS.get(stage, {}).items()}


@dataclass
class SmokeVideoPipelineOutput(BaseOutput):
    """The video and every intermediate, in the call's `output_type`.

    frames: "pil" lists of PIL frames, "np" (B, F, H, W, 3), "pt" (B, F, 3, H, W) in [0, 1], "latent" (B, C, F, h, w).
    psi: physical ψ, (B, H, W) array ("pil"/"np") or (B, 1, H, W) tensor ("pt"/"latent").
    psi_image: ψ's rainbow colormap (the OMCM input): PIL images, (B, H, W, 3) array or (B, 3, H, W) tensor in [0, 1].
    masked_sketch: the first-frame generator's condition, (B, H, W) array or (B, 1, H, W) tensor, strokes 1.
    first_frame: the generated first frame; styled_first_frame: after the style step (None without `style`).
    """

    frames: list[list[PIL.Image.Image]] | np.ndarray | torch.Tensor
    psi: np.ndarray | torch.Tensor
    psi_image: Images
    masked_sketch: np.ndarray | torch.Tensor
    first_frame: Images
    styled_first_frame: Images | None


class SmokeVideoPipeline(StyleLibraryMixin, CustomPipelineFolderMixin, DiffusionPipeline):
    r"""Sketch + prompt -> smoke video (sketch->ψ LDM, masked sketch->first frame LDM, optional style, OMCM video model).

    Components: `psi_cond_vae`, `psi_vae` ([`StreamFunctionAutoencoderKL`]), `psi_unet`, `psi_scheduler` (the ψ
    generator); `frame_cond_vae`, `frame_vae`, `frame_text_encoder` ([`CLIPTextModelWithProjection`]),
    `frame_tokenizer`, `frame_unet`, `frame_scheduler` (the first-frame generator, prompt-conditioned);
    `vae`, `text_encoder`, `tokenizer`, `unet` ([`UNetMotionControlModel`]), `motion_control_adapter`,
    `scheduler` (the video model, as in [`MotionControlVideoPipeline`]). `first_frame_guidance_scale` (config, saved
    in `model_index.json`): the first-frame stage's classifier-free guidance when a call names none; a pretrained
    first-frame stage brings its own (`SketchToFirstFramePipeline`'s `sampling_guidance_scale`);
    `first_frame_num_inference_steps` (config, None = the LDMs' steps) likewise its `sampling_num_inference_steps`;
    `psi_guidance_scale` (config) the sketch->ψ stage's sketch guidance (`SketchToStreamPipeline`), likewise;
    `video_guidance_scale` (config, default 7.5) the video stage's classifier-free guidance, likewise
    (`MotionControlVideoPipeline`'s `sampling_guidance_scale`).

    `save_pretrained` folders load with `SmokeVideoPipeline.from_pretrained(path)`, or with
    `diffusers.DiffusionPipeline.from_pretrained(path, trust_remote_code=True)`: diffusers finds a class outside its
    own package only through the folder's code file (`pipeline_folder`), and refuses to run it without the flag.
    """

    model_cpu_offload_seq = (
        "psi_cond_vae->psi_unet->psi_vae->frame_text_encoder->frame_cond_vae->frame_unet->frame_vae->"
        "text_encoder->motion_control_adapter->unet->vae"
    )

    def __init__(
        self,
        psi_cond_vae: AutoencoderKL,
        psi_vae: StreamFunctionAutoencoderKL,
        psi_unet: UNet2DModel,
        psi_scheduler: SchedulerMixin,
        frame_cond_vae: AutoencoderKL,
        frame_vae: AutoencoderKL,
        frame_text_encoder: CLIPTextModelWithProjection,
        frame_tokenizer: CLIPTokenizer,
        frame_unet: UNet2DModel,
        frame_scheduler: SchedulerMixin,
        vae: AutoencoderKL,
        text_encoder: CLIPTextModel,
        tokenizer: CLIPTokenizer,
        unet: UNetMotionControlModel,
        motion_control_adapter: MotionControlAdapter,
        scheduler: SchedulerMixin,
        preset_config: dict | None = None,
        first_frame_guidance_scale: float = 1.0,
        first_frame_num_inference_steps: int | None = None,
        psi_guidance_scale: float = 1.0,
        video_guidance_scale: float = DEFAULT_VIDEO_GUIDANCE_SCALE,
    ):
        super().__init__()
        self.register_modules(
            psi_cond_vae=psi_cond_vae,
            psi_vae=psi_vae,
            psi_unet=psi_unet,
            psi_scheduler=psi_scheduler,
            frame_cond_vae=frame_cond_vae,
            frame_vae=frame_vae,
            frame_text_encoder=frame_text_encoder,
            frame_tokenizer=frame_tokenizer,
            frame_unet=frame_unet,
            frame_scheduler=frame_scheduler,
            vae=vae,
            text_encoder=text_encoder,
            tokenizer=tokenizer,
            unet=unet,
            motion_control_adapter=motion_control_adapter,
            scheduler=scheduler,
        )
        self.register_to_config(preset_config=preset_config)  # the resolved preset it was built from, or None
        check_guidance_scale(first_frame_guidance_scale, "first_frame_guidance_scale")
        check_num_inference_steps(first_frame_num_inference_steps, "first_frame_num_inference_steps")
        check_guidance_scale(psi_guidance_scale, "psi_guidance_scale")
        check_guidance_scale(video_guidance_scale, "video_guidance_scale")
        self.register_to_config(
            first_frame_guidance_scale=float(first_frame_guidance_scale),
            first_frame_num_inference_steps=first_frame_num_inference_steps,
            psi_guidance_scale=float(psi_guidance_scale),
            video_guidance_scale=float(video_guidance_scale),
        )
        # Intermediate images are in [0, 1] already: no [-1, 1] denormalisation, no resizing.
        self.image_processor = VaeImageProcessor(do_resize=False, do_normalize=False)
        # The stage views, built once like diffusers' combined Kandinsky pipelines (`prior_pipe`, `decoder_pipe`).
        self._stage_pipelines = {stage: self._build_stage(stage) for stage in presets.STAGES}

    # ---- construction ----------------------------------------------------------------------------------------

    @classmethod
    def from_preset(cls, config: str | os.PathLike | dict = "tiny", seed: int | None = None) -> "SmokeVideoPipeline":
        """Random-weight pipeline from a preset name ("tiny", "sd15"), a dict or a JSON/YAML path (see `presets`).

        A dict's `"pretrained"` entry loads whole stages from local folders instead: `{"stream": folder of a saved
        SketchToStreamPipeline, "first_frame": ... SketchToFirstFramePipeline, "video": ... MotionControlVideoPipeline}`.
        `seed` (default: the config's `"seed"`, else 0) fixes the random weights. The resolved config, seed
        included, is recorded as `pipe.config.preset_config` (and saved in `model_index.json`), so
        `SmokeVideoPipeline.from_config(pipe.config)` builds the same pipeline again.
        """
        resolved = presets.resolve_config(config)
        if seed is not None:
            resolved = presets.resolve_config({**resolved, "seed": seed})  # validated like the config's own
        resolved.setdefault("seed", 0)
        pretrained = resolved.get("pretrained", {})
        components: dict[str, Any] = {}
        preset = (
            config if isinstance(config, str) else os.fspath(config) if isinstance(config, os.PathLike) else "dict"
        )
        random = prov.Provenance("random-preset", {"preset": preset, "seed": resolved["seed"]})
        stages: dict[str, prov.Provenance | None] = {}
        # a trained stage brings the sampling defaults it was measured best with (guidance, steps)
        sampling_settings: dict[str, Any] = {}
        for stage, spec in presets.STAGES.items():
            if stage in pretrained:
                folder = pretrained[stage]
                if not os.path.isdir(folder):
                    raise ValueError(
                        f"config['pretrained'][{stage!r}]: expected a local pipeline folder, got {folder!r}"
                    )
                stage_pipe = _STAGE_PIPELINES[stage].from_pretrained(folder, local_files_only=True)
                parts, stages[stage] = stage_pipe.components, stage_pipe.provenance
                sampling_settings.update(stage_sampling_settings(stage, stage_pipe))
            else:
                parts, stages[stage] = build_stage_components(stage, resolved), random
            components.update({spec.prefix + key: parts[key] for key in spec.keys})
        pipe = cls(**components, preset_config=resolved, **sampling_settings)
        pipe.provenance = prov.combine(stages) if pretrained else random
        return pipe

    @classmethod
    def from_config(
        cls, config: str | os.PathLike | Mapping = "tiny", seed: int | None = None, **kwargs
    ) -> "SmokeVideoPipeline":
        """`ConfigMixin.from_config` for this pipeline: a pipeline's own `config` (or `model_index.json` contents)
        builds the pipeline its `preset_config` records; a preset name, dict or path is `from_preset(config, seed)`.
        """
        if kwargs:
            raise ValueError(f"SmokeVideoPipeline.from_config: expected only config and seed, got {sorted(kwargs)}")
        if isinstance(config, Mapping) and ("preset_config" in config or "_class_name" in config):  # pipe.config
            recorded = config.get("preset_config")
            if recorded is None:
                raise ValueError(
                    "config: expected a pipeline config that records its preset_config (pipelines built by "
                    "from_preset do), got one without (e.g. from from_pipelines); use from_preset or from_pipelines"
                )
            return cls.from_preset(copy.deepcopy(dict(recorded)), seed=seed)
        return cls.from_preset(config, seed=seed)

    @classmethod
    def from_pipelines(
        cls,
        stream: SketchToStreamPipeline,
        first_frame: SketchToFirstFramePipeline,
        video: MotionControlVideoPipeline,
    ) -> "SmokeVideoPipeline":
        """Compose three stage pipelines (e.g. each loaded from its own local folder, or `MotionControlVideoPipeline.from_sd15`)."""
        components: dict[str, Any] = {}
        stages = {"stream": stream, "first_frame": first_frame, "video": video}
        for stage, pipe in stages.items():
            spec = presets.STAGES[stage]
            components.update({spec.prefix + key: pipe.components[key] for key in spec.keys})
        settings = {k: v for stage, pipe in stages.items() for k, v in stage_sampling_settings(stage, pipe).items()}
        composed = cls(**components, **settings)
        composed.provenance = prov.combine({stage: pipe.provenance for stage, pipe in stages.items()})
        return composed

    def first_frame_sampling(
        self, guidance_scale: float | None = None, num_inference_steps: int | None = None, ldm_steps: int = 25
    ) -> tuple[float, int]:
        """The first frame's (guidance, steps) for a call: what the call names, else this pipeline's config
        (`first_frame_guidance_scale`, `first_frame_num_inference_steps`), else (steps) the LDMs' `ldm_steps`."""
        check_num_inference_steps(num_inference_steps, "first_frame_num_inference_steps")
        guidance = self.config.first_frame_guidance_scale if guidance_scale is None else guidance_scale
        return guidance, num_inference_steps or self.config.first_frame_num_inference_steps or ldm_steps

    def sampling_defaults(self) -> dict[str, Any]:
        """The sampling defaults this pipeline records (its `__init__` keywords): every stage's and the video's."""
        return {key: self.config[key] for table in STAGE_SAMPLING_DEFAULTS.values() for key in table}

    def _build_stage(self, stage: str) -> DiffusionPipeline:
        """The stage pipeline on this pipeline's components (the same objects: no copy); its bar says which stage."""
        spec = presets.STAGES[stage]
        settings = {own: self.config[combined] for combined, own in STAGE_SAMPLING_DEFAULTS.get(stage, {}).items()}
        pipe = _STAGE_PIPELINES[stage](**{key: getattr(self, spec.prefix + key) for key in spec.keys}, **settings)
        pipe.set_progress_bar_config(**{"desc": STAGE_LABELS[stage], **getattr(self, "_progress_bar_config", {})})
        return pipe

    def _warn_if_random(self) -> None:
        """Warn once per pipeline whose weights are random (a preset), as `smoke-video generate` says so too."""
        record = self.provenance
        if record is not None and record.is_random and not self.__dict__.get("_warned_random"):
            self.__dict__["_warned_random"] = True
            warnings.warn(
                f"SmokeVideoPipeline: random weights ({record.describe()}): the video shows the mechanics, not "
                "smoke; load trained weights with from_pretrained",
                RandomWeightsWarning,
                stacklevel=3,
            )

    def __setattr__(self, name: str, value: Any) -> None:
        super().__setattr__(name, value)
        stages = self.__dict__.get("_stage_pipelines")
        if stages is not None and name in _STAGE_OF_COMPONENT:  # a replaced component: rebuild its stage's view
            stage = _STAGE_OF_COMPONENT[name]
            stages[stage] = self._build_stage(stage)

    def set_progress_bar_config(self, **kwargs) -> None:
        super().set_progress_bar_config(**kwargs)
        for stage, pipe in self._stage_pipelines.items():
            pipe.set_progress_bar_config(**{"desc": STAGE_LABELS[stage], **kwargs})

    @property
    def stream_pipeline(self) -> SketchToStreamPipeline:
        """The sketch -> ψ stage on this pipeline's `psi_*` components (built once, rebuilt when one is replaced)."""
        return self._stage_pipelines["stream"]

    @property
    def first_frame_pipeline(self) -> SketchToFirstFramePipeline:
        """The masked sketch -> first frame stage on the `frame_*` components."""
        return self._stage_pipelines["first_frame"]

    @property
    def video_pipeline(self) -> MotionControlVideoPipeline:
        """The prompt + first frame + ψ -> video stage on the video components."""
        return self._stage_pipelines["video"]

    @property
    def default_size(self) -> tuple[int, int]:
        """(height, width) of the video U-Net's configured sample size, in pixels."""
        size = self.unet.config.sample_size or 64
        h, w = (size, size) if isinstance(size, int) else tuple(size)
        factor = self.video_pipeline.vae_scale_factor
        return h * factor, w * factor

    # ---- the call ----------------------------------------------------------------------------------------------

    def check_inputs(self, *args: Any) -> None:
        """Raise a ValueError saying what was expected and what came in (`smoke_video_call.check_call_inputs`)."""
        check_call_inputs(self, *args)

    max_call_seconds: float = call_checks.MAX_CALL_SECONDS  # a call estimated to run longer is refused

    @torch.no_grad()
    def __call__(
        self,
        sketch: SketchInput | list[SketchInput],
        prompt: str | list[str],
        *,
        first_frame_sketch: SketchInput | list[SketchInput] | None = None,
        erase_mask: SketchInput | list[SketchInput] | None = None,
        style: LoRAStyleStep | str | os.PathLike | None = None,
        num_frames: int = 16,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int | None = None,
        sketch_num_inference_steps: int | None = None,
        guidance_scale: float | None = None,
        first_frame_guidance_scale: float | None = None,
        first_frame_num_inference_steps: int | None = None,
        psi_guidance_scale: float | None = None,
        negative_prompt: str | list[str] | None = None,
        motion_scale: float = 1.0,
        motion_control_timestep_threshold: int | None = None,
        guide_scale: float | None = None,
        strength: float | None = None,
        noise_warp: bool | None = None,
        residual_scale: float | None = None,
        noise_correlation: float | None = None,
        first_frame_replacement: bool = True,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],  # noqa: B006 (diffusers' signature)
    ) -> SmokeVideoPipelineOutput | tuple:
        r"""Generate a smoke video whose motion follows the sketch's stream function.

        Args:
            sketch: streamline sketch(es): path, PIL, array or tensor, any size/polarity (`sketch_input` rules).
            prompt: text prompt, or one per sketch; both the first-frame stage (its colours) and the video model
                read it.
            first_frame_sketch: the masked sketch for the first frame; `erase_mask` instead erases a region of
                `sketch` (white / 1 = erase; give it the sketch's size so both letterbox alike); neither: the whole
                sketch conditions the first frame.
            style: a `LoRAStyleStep` applied to the first frame before the video model, or a style's name
                (`available_styles()`) or LoRA folder: `load_style(style)` at the style's recorded settings.
            guidance_scale: the video stage's classifier-free guidance; None: the pipeline's `video_guidance_scale`
                config (the trained model's recorded default).
            num_frames, negative_prompt, motion_scale, motion_control_timestep_threshold,
            guide_scale, strength, noise_warp, residual_scale, noise_correlation, first_frame_replacement,
            latents, callback_on_step_end(_tensor_inputs): the video model's (`MotionControlVideoPipeline`; the
                generated ψ feeds its advected or physics first-frame guide when its U-Net has one, and the warped
                noise; `strength`, `noise_warp` and `residual_scale` default to what the video U-Net records);
                `negative_prompt` is also the first frame's when `first_frame_guidance_scale` > 1.
            first_frame_guidance_scale: the first-frame stage's classifier-free guidance (1 = none); None: the
                pipeline's `first_frame_guidance_scale` config (the trained stage's, 1 for a preset).
            num_inference_steps: video denoising steps; None: the video U-Net's `sampling_num_inference_steps`
                (the trained stage's), else 25. `sketch_num_inference_steps` those of the two LDMs (default
                `num_inference_steps` when given, else 25). first_frame_num_inference_steps: the first-frame LDM's; None: the pipeline's
                `first_frame_num_inference_steps` config (the trained stage's `sampling_num_inference_steps`),
                or the LDMs' steps when it records none. generator: shared by all stages, in order.
            psi_guidance_scale: the sketch->ψ stage's sketch guidance against the blank sketch (1 = none; > 1
                follows the strokes more closely); None: the pipeline's `psi_guidance_scale` config (the trained
                stage's, 1 for a preset).
            height, width: one size for every stage; default the video U-Net's sample size.
            output_type: "pil", "np", "pt" or "latent" (video latents; intermediates as tensors).
        """
        call_checks.check_bool("return_dict", return_dict)  # not part of the staged run's options
        options = dict(locals())  # this call's arguments, for the staged run
        del options["self"], options["return_dict"]
        call = self.prepare_call(**options)
        self._warn_if_random()
        results: dict[str, Any] = {}
        for _, tensors in self.generate_stages(call):
            results.update(tensors)

        # 6. Intermediates in the requested output type ("latent": tensors, like "pt")
        image_type = "pt" if output_type == "latent" else output_type
        tensors = image_type == "pt"
        psi, masked_sketch, styled = results["psi"], call.masked_sketch, results["styled_first_frame"]
        output = SmokeVideoPipelineOutput(
            frames=results["frames"],
            psi=psi if tensors else psi[:, 0].cpu().numpy(),
            psi_image=self.image_processor.postprocess(results["psi_image"], output_type=image_type),
            masked_sketch=masked_sketch if tensors else masked_sketch[:, 0].cpu().numpy(),
            first_frame=self.image_processor.postprocess(results["first_frame"], output_type=image_type),
            styled_first_frame=None if styled is None else self.image_processor.postprocess(styled, image_type),
        )
        return output if return_dict else output.to_tuple()

    def prepare_call(
        self, sketch: SketchInput | list[SketchInput], prompt: str | list[str], **options: Any
    ) -> PreparedCall:
        """Step 1 of a call: its inputs checked and normalised (the sketch read once) and its settings resolved,
        before any stage runs. `options`: `__call__`'s keyword arguments; the rest take `__call__`'s defaults."""
        bound = inspect.signature(type(self).__call__).bind(self, sketch, prompt, **options)
        bound.apply_defaults()
        return prepare_call(self, bound.arguments)

    @torch.no_grad()
    def generate_stages(
        self, call: PreparedCall, step_callbacks: Mapping[str, Callable] | None = None
    ) -> Iterator[tuple[str, dict[str, Any]]]:
        """Steps 2-5 of a call, one stage at a time: yields (stage, its outputs as tensors) after each of "stream"
        (psi, psi_image), "first_frame" (first_frame, styled_first_frame) and "video" (frames, in the call's
        output_type). `step_callbacks`: a `callback_on_step_end` for the "stream" / "first_frame" stages (the
        video stage's is the call's own)."""
        callbacks = dict(step_callbacks or {})

        # 2. Sketch -> ψ and its rainbow image
        stream = self.stream_pipeline(
            cond_latents=self.stream_pipeline.encode_condition(call.sketches),
            height=call.height,
            width=call.width,
            num_inference_steps=call.ldm_steps,
            guidance_scale=call.psi_guidance_scale,  # None: the stage view's own, built from psi_guidance_scale
            generator=call.generator,
            output_type="pt",
            callback_on_step_end=callbacks.get("stream"),
        )
        psi, psi_image = stream.psi, stream.psi_image  # (B, 1, H, W) physical; (B, 3, H, W) in [0, 1]
        yield "stream", {"psi": psi, "psi_image": psi_image}

        # 3. Masked sketch + prompt -> first frame
        first_frame = self.first_frame_pipeline(
            prompt=call.prompts,
            cond_latents=self.first_frame_pipeline.encode_condition(call.masked_sketch),
            guidance_scale=call.first_frame_guidance_scale,
            negative_prompt=call.video_options["negative_prompt"],
            height=call.height,
            width=call.width,
            num_inference_steps=call.first_frame_num_inference_steps,
            generator=call.generator,
            output_type="pt",
            callback_on_step_end=callbacks.get("first_frame"),
        ).images  # (B, 3, H, W) in [0, 1]

        # 4. Optional style step
        styled = call.style(first_frame, call.prompt, generator=call.generator) if call.style is not None else None
        yield "first_frame", {"first_frame": first_frame, "styled_first_frame": styled}

        # 5. Prompt + first frame + ψ image -> video. An OMCM trained on the raw sketch (`condition="sketch"`,
        # the VidSketch-style baseline of Table 7.1) is fed the sketch instead of the ψ image. A styled video
        # decodes with the style base's autoencoder when it shares the video's latent space (style_decoding.py).
        sketch_control = getattr(self.motion_control_adapter.config, "condition", "psi_image") == "sketch"
        with decoding_with_style(self.video_pipeline, call.style if styled is not None else None):
            frames = self.video_pipeline(
                call.prompts,
                first_frame=styled if styled is not None else first_frame,
                psi_images=call.sketches if sketch_control else psi_image,
                psi=psi,  # for a U-Net whose first-frame guide is carried along ψ
                height=call.height,
                width=call.width,
                generator=call.generator,
                **call.video_options,
            ).frames
        self.maybe_free_model_hooks()
        yield "video", {"frames": frames}
