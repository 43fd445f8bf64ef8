"""Masked sketch + prompt -> first smoke frame: the second stage of `SmokeVideoPipeline`.

The first frame follows the prompt (its smoke colour and background): the stage has a small CLIP text encoder
of its own (`CLIPTextModelWithProjection`), whose projected pooled embedding - width = the U-Net's time-embedding
width - enters the `UNet2DModel` through `class_embed_type="identity"`, i.e. it is added to the time embedding
that every ResNet block receives (the class conditioning of Dhariwal & Nichol 2021; unCLIP's decoder adds its
CLIP image embedding to the time embedding the same way). Chosen over cross-attention (`UNet2DConditionModel`)
because what the prompt sets here - smoke colour, background, thickness - is global, not spatial; the masked
sketch (concatenated, unchanged) says where. It keeps the stage's `UNet2DModel`, its concatenated condition and
its cost (one vector per image, no attention over tokens). Classifier-free guidance (Ho & Salimans 2022) uses
the empty prompt as the unconditional one; `train_first_frame_ldm` drops prompts with probability
`--prompt_dropout` (default 0.1) so that it is learned.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import AutoencoderKL, DiffusionPipeline, UNet2DModel
from diffusers.schedulers.scheduling_utils import SchedulerMixin
from transformers import CLIPTextModelWithProjection, CLIPTokenizer

from smoke_video.pipelines.call_checks import check_one_of
from smoke_video.pipelines.latents import concat_condition
from smoke_video.pipelines.pipeline_sketch_conditioned_ldm import (
    SketchConditionedLDMPipeline,
    SketchConditionedLDMPipelineOutput,
    check_guidance_scale,
    check_num_inference_steps,
)
from smoke_video.pipelines.sketch_input import SketchInput


def tokenize_prompts(tokenizer: CLIPTokenizer, prompts: list[str]) -> torch.Tensor:
    """Prompts -> token ids (B, model_max_length), padded and truncated (training tokenizes the same way)."""
    return tokenizer(
        prompts, padding="max_length", max_length=tokenizer.model_max_length, truncation=True, return_tensors="pt"
    ).input_ids


def pooled_prompt_embeds(text_encoder: CLIPTextModelWithProjection, input_ids: torch.Tensor) -> torch.Tensor:
    """Token ids (B, L) -> the projected pooled CLIP embedding (B, projection_dim): the first-frame U-Net's input."""
    return text_encoder(input_ids).text_embeds


DEFAULT_NUM_INFERENCE_STEPS = 50  # a first-frame call's steps when neither it nor the pipeline's config names any


class SketchToFirstFramePipeline(SketchConditionedLDMPipeline):
    r"""Masked sketch + prompt -> first smoke frame (Dissertation Sec. 7.1.2, 7.1.4, the first-frame generator).

    Args:
        cond_vae ([`AutoencoderKL`]): encodes the masked sketch into the condition latent.
        vae ([`AutoencoderKL`]): encodes/decodes the 3-channel smoke frame.
        text_encoder ([`CLIPTextModelWithProjection`]): the prompt -> projected pooled embedding, `projection_dim` =
            the U-Net's time-embedding width.
        tokenizer ([`CLIPTokenizer`]): the text encoder's tokenizer.
        unet ([`UNet2DModel`]): `class_embed_type="identity"`; in_channels = vae + cond_vae latent channels.
        scheduler ([`SchedulerMixin`]): any diffusers scheduler.
        sampling_guidance_scale (`float`, default 1): the classifier-free guidance a call uses when it names none;
            recorded in `model_index.json` by the training script (`--sampling_guidance_scale`), like SDXL's
            `force_zeros_for_empty_prompt`, since the best value belongs to the trained weights.
        sampling_num_inference_steps (`int`, optional): the denoising steps a call uses when it names none (None: 50);
            recorded by the training script (`--sampling_num_inference_steps`) with the same reasoning: an ancestral
            sampler (DDPMScheduler) keeps the prompt's colour better with more steps on the shipped weights.
    """

    model_cpu_offload_seq = "text_encoder->cond_vae->unet->vae"
    sketch_argument = "masked_sketch"

    def __init__(
        self,
        cond_vae: AutoencoderKL,
        vae: AutoencoderKL,
        text_encoder: CLIPTextModelWithProjection,
        tokenizer: CLIPTokenizer,
        unet: UNet2DModel,
        scheduler: SchedulerMixin,
        sampling_guidance_scale: float = 1.0,
        sampling_num_inference_steps: int | None = None,
    ):
        super().__init__(cond_vae=cond_vae, vae=vae, unet=unet, scheduler=scheduler)
        self.register_modules(text_encoder=text_encoder, tokenizer=tokenizer)
        check_guidance_scale(sampling_guidance_scale, "sampling_guidance_scale")
        check_num_inference_steps(sampling_num_inference_steps, "sampling_num_inference_steps")
        self.register_to_config(
            sampling_guidance_scale=float(sampling_guidance_scale),
            sampling_num_inference_steps=sampling_num_inference_steps,
        )
        self._prompt_inputs: tuple | None = None  # during a call: its prompt arguments, for `prepare_call`
        self._prompt_embeds: torch.Tensor | None = None  # during a call: (B, P), or (2B, P) [negative, positive]

    def check_prompt_inputs(
        self,
        prompt: str | list[str] | None,
        prompt_embeds: torch.Tensor | None,
        negative_prompt: str | list[str] | None,
        negative_prompt_embeds: torch.Tensor | None,
        guidance_scale: float,
        batch_size: int,
    ) -> None:
        """Raise a ValueError saying what was expected and what came in."""
        check_one_of("prompt / prompt_embeds", prompt, prompt_embeds)
        check_one_of(
            "negative_prompt / negative_prompt_embeds", negative_prompt, negative_prompt_embeds, required=False
        )
        if self.unet.config.class_embed_type != "identity":
            raise ValueError(
                f"unet.class_embed_type: expected 'identity' (the prompt embedding is added to the time embedding), "
                f"got {self.unet.config.class_embed_type!r}"
            )
        width = self.unet.time_embedding.linear_2.out_features
        if self.text_encoder.config.projection_dim != width:
            raise ValueError(
                f"text_encoder.projection_dim: expected the U-Net's time-embedding width {width}, "
                f"got {self.text_encoder.config.projection_dim}"
            )
        for name, text in (("prompt", prompt), ("negative_prompt", negative_prompt)):
            if text is None or isinstance(text, str):
                continue
            if not (isinstance(text, (list, tuple)) and all(isinstance(t, str) for t in text)):
                raise ValueError(f"{name}: expected a string or a list of strings, got {type(text).__name__}")
            if len(text) not in (1, batch_size):
                raise ValueError(f"{name}: expected 1 or {batch_size} prompts (one per sketch), got {len(text)}")
        for name, embeds in (("prompt_embeds", prompt_embeds), ("negative_prompt_embeds", negative_prompt_embeds)):
            if embeds is None:
                continue
            if not (isinstance(embeds, torch.Tensor) and embeds.ndim == 2 and embeds.shape[1] == width):
                got = tuple(embeds.shape) if isinstance(embeds, torch.Tensor) else type(embeds).__name__
                raise ValueError(f"{name}: expected (B, {width}) (`encode_prompt`'s output), got {got}")
            if embeds.shape[0] not in (1, batch_size):
                raise ValueError(f"{name}: expected 1 or {batch_size} rows (one per sketch), got {embeds.shape[0]}")
        check_guidance_scale(guidance_scale, "guidance_scale")

    def encode_prompt(
        self,
        prompt: str | list[str] | None,
        batch_size: int,
        device: torch.device,
        do_classifier_free_guidance: bool,
        negative_prompt: str | list[str] | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(prompt_embeds (B, P), negative_prompt_embeds (B, P) or None without guidance); the negative default is the
        empty prompt (what prompt dropout trains as "no prompt")."""

        def encode(texts: str | list[str]) -> torch.Tensor:
            texts = [texts] if isinstance(texts, str) else list(texts)
            input_ids = tokenize_prompts(self.tokenizer, texts).to(self.text_encoder.device)
            return pooled_prompt_embeds(self.text_encoder, input_ids)

        if prompt_embeds is None:
            prompt_embeds = encode(prompt)
        prompt_embeds = prompt_embeds.to(device=device, dtype=self.unet.dtype).expand(batch_size, -1)
        if not do_classifier_free_guidance:
            return prompt_embeds, None
        if negative_prompt_embeds is None:
            negative_prompt_embeds = encode("" if negative_prompt is None else negative_prompt)
        negative_prompt_embeds = negative_prompt_embeds.to(device=device, dtype=self.unet.dtype)
        return prompt_embeds, negative_prompt_embeds.expand(batch_size, -1)

    def predict_noise(self, latents: torch.Tensor, t: torch.Tensor, cond_latents: torch.Tensor) -> torch.Tensor:
        """The U-Net's output with the prompt embedding; guided (Ho & Salimans 2022) when guidance_scale > 1."""
        model_input = concat_condition(self.scheduler.scale_model_input(latents, t), cond_latents).to(self.unet_dtype)
        if not self.do_classifier_free_guidance:
            return self.unet(model_input, t, class_labels=self._prompt_embeds).sample
        negative, positive = self.unet(torch.cat([model_input] * 2), t, class_labels=self._prompt_embeds).sample.chunk(
            2
        )
        return negative + self.guidance_scale * (positive - negative)

    @torch.no_grad()
    def __call__(
        self,
        masked_sketch: SketchInput | list[SketchInput] | None = None,
        prompt: str | list[str] | None = None,
        height: int | None = None,
        width: int | None = None,
        num_inference_steps: int | None = None,
        guidance_scale: float | None = None,
        negative_prompt: str | list[str] | None = None,
        eta: float = 0.0,
        generator: torch.Generator | list[torch.Generator] | None = None,
        latents: torch.Tensor | None = None,
        prompt_embeds: torch.Tensor | None = None,
        negative_prompt_embeds: torch.Tensor | None = None,
        output_type: str = "pil",
        return_dict: bool = True,
        callback_on_step_end: Callable[[DiffusionPipeline, int, int, dict], dict] | None = None,
        callback_on_step_end_tensor_inputs: list[str] = ["latents"],  # noqa: B006 (diffusers' signature)
        cond_latents: torch.Tensor | None = None,
    ) -> SketchConditionedLDMPipelineOutput | tuple:
        r"""Generate one first frame per masked sketch, in the colours the prompt names.

        Args:
            masked_sketch: path, PIL image, array or tensor, or a list (see `smoke_video.pipelines.sketch_input`);
                or `cond_latents`, already encoded (`encode_condition`).
            prompt: a string (every sketch) or one per sketch; or `prompt_embeds` (B or 1, P), already encoded
                (`encode_prompt`), as diffusers pipelines take them.
            guidance_scale: classifier-free guidance weight; > 1 also runs the U-Net on `negative_prompt` (default the
                empty prompt, or `negative_prompt_embeds`). Meaningful for a U-Net trained with prompt dropout.
                None: the pipeline's `sampling_guidance_scale` (1 unless its training recorded another).
            num_inference_steps: None: the pipeline's `sampling_num_inference_steps`, or 50 if it records none.
            The rest as in [`SketchConditionedLDMPipeline.__call__`].
        """
        # The base call: the condition first (it sets the batch size), then the prompt (`prepare_call`)
        if num_inference_steps is None:
            num_inference_steps = self.config.sampling_num_inference_steps or DEFAULT_NUM_INFERENCE_STEPS
        self._prompt_inputs = (prompt, prompt_embeds, negative_prompt, negative_prompt_embeds)
        try:
            return super().__call__(
                masked_sketch,
                height=height,
                width=width,
                num_inference_steps=num_inference_steps,
                guidance_scale=guidance_scale,
                eta=eta,
                generator=generator,
                latents=latents,
                output_type=output_type,
                return_dict=return_dict,
                callback_on_step_end=callback_on_step_end,
                callback_on_step_end_tensor_inputs=callback_on_step_end_tensor_inputs,
                cond_latents=cond_latents,
            )
        finally:
            self._prompt_inputs = None

    def prepare_call(self, batch_size: int) -> None:
        """The call's prompt checked and encoded (negative first, as diffusers concatenates them)."""
        prompt, prompt_embeds, negative_prompt, negative_prompt_embeds = self._prompt_inputs
        self.check_prompt_inputs(
            prompt, prompt_embeds, negative_prompt, negative_prompt_embeds, self.guidance_scale, batch_size
        )
        positive, negative = self.encode_prompt(
            prompt,
            batch_size,
            self._execution_device,
            self.do_classifier_free_guidance,
            negative_prompt,
            prompt_embeds,
            negative_prompt_embeds,
        )
        self._prompt_embeds = positive if negative is None else torch.cat([negative, positive])

    def end_call(self) -> None:
        super().end_call()
        self._prompt_embeds = None
