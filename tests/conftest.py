"""Test-wide settings (nothing may reach a model hub) and the shared `run_cli` fixture."""

import os

import pytest


os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")


@pytest.fixture
def run_cli(capsys):
    """`run_cli(argv) -> (exit code, stderr)`; argparse's own errors (SystemExit) count as exit codes."""
    from smoke_video.cli.main import main

    def run(argv: list[str]) -> tuple[int, str]:
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        return code, capsys.readouterr().err

    return run


def _tiny_img2img(cross_attention_dim: int = 16):
    """A tiny random SD img2img pipeline, built like diffusers' `get_dummy_components` for
    StableDiffusionImg2ImgPipeline, smaller: each part seeded with 0, so every call builds the same weights
    (`cross_attention_dim`: another architecture, for a LoRA that must not load)."""
    import torch
    from diffusers import AutoencoderKL, DDIMScheduler, StableDiffusionImg2ImgPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    from smoke_video.text import build_offline_clip_tokenizer

    tokenizer = build_offline_clip_tokenizer()
    torch.manual_seed(0)
    unet = UNet2DConditionModel(
        block_out_channels=(8, 16),
        layers_per_block=1,
        sample_size=8,
        in_channels=4,
        out_channels=4,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=cross_attention_dim,
        attention_head_dim=2,
        norm_num_groups=2,
    )
    torch.manual_seed(0)
    vae = AutoencoderKL(
        block_out_channels=(8, 8),
        in_channels=3,
        out_channels=3,
        down_block_types=("DownEncoderBlock2D",) * 2,
        up_block_types=("UpDecoderBlock2D",) * 2,
        latent_channels=4,
        norm_num_groups=2,
    )
    torch.manual_seed(0)
    text_encoder = CLIPTextModel(
        CLIPTextConfig(
            vocab_size=len(tokenizer),
            hidden_size=cross_attention_dim,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            bos_token_id=tokenizer.bos_token_id,
            eos_token_id=tokenizer.eos_token_id,
            pad_token_id=tokenizer.pad_token_id,
        )
    )
    pipe = StableDiffusionImg2ImgPipeline(
        vae=vae,
        text_encoder=text_encoder,
        tokenizer=tokenizer,
        unet=unet,
        scheduler=DDIMScheduler(
            beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012, clip_sample=False, steps_offset=1
        ),
        safety_checker=None,
        feature_extractor=None,
        requires_safety_checker=False,
    )
    pipe.set_progress_bar_config(disable=True)
    return pipe


@pytest.fixture(scope="session")
def tiny_img2img():
    """`tiny_img2img()`: a new tiny random SD img2img pipeline (the LoRA style step's base), the same weights on
    every call."""
    return _tiny_img2img


def _save_random_lora(pipe, folder, seed: int = 1) -> None:
    """A random (non-zero) LoRA on the U-Net's attention projections, in diffusers' `save_lora_weights` format."""
    import torch
    from diffusers import StableDiffusionImg2ImgPipeline
    from diffusers.utils import convert_state_dict_to_diffusers
    from peft import LoraConfig
    from peft.utils import get_peft_model_state_dict

    unet = pipe.unet
    torch.manual_seed(seed)
    config = LoraConfig(
        r=4, lora_alpha=4, target_modules=["to_q", "to_k", "to_v", "to_out.0"], init_lora_weights=False
    )
    unet.add_adapter(config, adapter_name="saved")
    layers = convert_state_dict_to_diffusers(get_peft_model_state_dict(unet, adapter_name="saved"))
    StableDiffusionImg2ImgPipeline.save_lora_weights(folder, unet_lora_layers=layers, safe_serialization=True)
    unet.delete_adapters("saved")


@pytest.fixture(scope="session")
def tiny_styled_model(tmp_path_factory):
    """A saved tiny-preset SmokeVideoPipeline folder with the style layout: `style_base/` (a tiny img2img
    pipeline) and `styles/tiny/` (a random LoRA of it and its style.json); also `other_lora/`, a LoRA of another
    architecture (a wider cross-attention). Returns the folder."""
    import json

    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    root = tmp_path_factory.mktemp("styled_model")
    folder = root / "model"
    SmokeVideoPipeline.from_preset("tiny").save_pretrained(folder)
    base = _tiny_img2img()
    base.save_pretrained(folder / "style_base")
    style = folder / "styles" / "tiny"
    _save_random_lora(base, style)
    record = {"name": "tiny", "trigger": "sks", "prompt": "sks style smoke", "strength": 0.6, "lora_scale": 1.0,
              "num_inference_steps": 4, "guidance_scale": 1.0}  # fmt: skip
    (style / "style.json").write_text(json.dumps(record))
    _save_random_lora(_tiny_img2img(cross_attention_dim=24), root / "other_lora")
    return folder
