"""A model folder's styles: style_base/ + styles/NAME/ load as a LoRAStyleStep; the call takes a style by name."""

import pytest
import torch
from diffusers import StableDiffusionImg2ImgPipeline

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.pipelines.style_library import LORA_FILE


@pytest.fixture(scope="module")
def pipe(tiny_styled_model):
    pipe = SmokeVideoPipeline.from_pretrained(tiny_styled_model)
    pipe.set_progress_bar_config(disable=True)
    return pipe


def frame() -> torch.Tensor:
    return torch.rand(1, 3, 16, 16, generator=torch.Generator().manual_seed(3))


def run(step: LoRAStyleStep) -> torch.Tensor:
    return step(frame(), "white smoke", generator=torch.Generator().manual_seed(0))


def test_the_base_is_a_plain_diffusers_img2img_folder_that_takes_the_lora(tiny_styled_model):
    base = StableDiffusionImg2ImgPipeline.from_pretrained(tiny_styled_model / "style_base")
    base.load_lora_weights(tiny_styled_model / "styles" / "tiny", weight_name=LORA_FILE)  # diffusers alone
    assert "default_0" in base.unet.peft_config


def test_a_shipped_style_changes_the_frame_and_scale_0_is_img2img_without_it(pipe, tiny_styled_model):
    assert pipe.available_styles() == ["tiny"]
    styled = pipe.load_style("tiny")
    assert (styled.prompt, styled.strength, styled.num_inference_steps) == ("sks style smoke", 0.6, 4)
    on = run(styled)
    off = run(pipe.load_style("tiny", lora_scale=0.0))
    base = StableDiffusionImg2ImgPipeline.from_pretrained(tiny_styled_model / "style_base", safety_checker=None)
    base.set_progress_bar_config(disable=True)
    plain = run(LoRAStyleStep(base, prompt="sks style smoke", strength=0.6, num_inference_steps=4, guidance_scale=1.0))
    assert (on - plain).abs().max() > 1e-3
    assert torch.allclose(off, plain, atol=1e-5)
    assert torch.equal(run(pipe.load_style("tiny")), on)  # loaded once, the same again


def test_a_lora_folder_loads_too_and_the_call_takes_a_style_by_name(pipe, tiny_styled_model):
    assert isinstance(pipe.load_style(tiny_styled_model / "styles" / "tiny"), LoRAStyleStep)
    sketch = torch.zeros(64, 64)
    sketch[16:48, 30:34] = 1.0  # one stroke
    out = pipe(
        sketch, "white smoke", style="tiny", num_frames=2, num_inference_steps=2,
        generator=torch.Generator().manual_seed(0), output_type="pt",
    )  # fmt: skip
    assert out.styled_first_frame is not None and (out.styled_first_frame - out.first_frame).abs().max() > 1e-3


@pytest.mark.parametrize(
    "style, kwargs, message",
    [
        ("nope", {}, r"style: expected one of the model's styles \['tiny'\] or a folder holding"),
        ("tiny", {"strength": 0.0}, r"style strength: expected a number in \(0, 1\], got 0.0"),
        ("tiny", {"strength": 1.5}, r"style strength: expected a number in \(0, 1\], got 1.5"),
        ("tiny", {"lora_scale": float("nan")}, r"style scale: expected a number in \[0, 10\]"),
    ],
)
def test_bad_styles_are_one_clear_error(pipe, style, kwargs, message):
    with pytest.raises(ValueError, match=message):
        pipe.load_style(style, **kwargs)


def test_a_lora_of_another_architecture_is_refused(pipe, tiny_styled_model):
    with pytest.raises(
        ValueError, match=r"expected LoRA weights for this model's UNet2DConditionModel \(another arch"
    ):
        pipe.load_style(tiny_styled_model.parent / "other_lora")


def test_a_pipeline_without_a_folder_has_no_styles():
    pipe = SmokeVideoPipeline.from_preset("tiny")
    assert pipe.available_styles() == []
    with pytest.raises(ValueError, match="expected one of the model's styles"):
        pipe.load_style("inkwash")


def test_a_file_that_diffusers_would_load_only_in_part_is_refused(pipe, tiny_styled_model, tmp_path):
    """convert_state_dict_to_diffusers renames only attention keys; diffusers then drops them without an error."""
    from diffusers import StableDiffusionImg2ImgPipeline as Img2Img
    from diffusers.utils import convert_state_dict_to_diffusers
    from peft import LoraConfig
    from peft.utils import get_peft_model_state_dict

    unet = Img2Img.from_pretrained(tiny_styled_model / "style_base").unet
    unet.add_adapter(LoraConfig(r=2, lora_alpha=2, target_modules=["to_q", "conv1"], init_lora_weights=False))
    mixed = convert_state_dict_to_diffusers(get_peft_model_state_dict(unet))
    Img2Img.save_lora_weights(tmp_path, unet_lora_layers=mixed, safe_serialization=True)
    with pytest.raises(ValueError, match="LoRA layers to load, got .* that diffusers did not apply"):
        pipe.load_style(tmp_path)


def test_a_checked_lora_loads_without_the_libraries_notices(tiny_styled_model, capfd):
    """The tiny LoRA has no text-encoder keys and the second folder is a second adapter: diffusers and peft would
    each print a notice; our own checks say what matters, so a user sees none of them."""
    import shutil
    import warnings

    from diffusers.utils import logging as diffusers_logging

    pipe = SmokeVideoPipeline.from_pretrained(tiny_styled_model)  # its own style cache
    verbosity = diffusers_logging.get_verbosity()
    second = tiny_styled_model.parent / "second_style"
    shutil.copytree(tiny_styled_model / "styles" / "tiny", second, dirs_exist_ok=True)
    capfd.readouterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipe.load_style("tiny")
        pipe.load_style(second)
    err = capfd.readouterr().err
    assert "No LoRA keys" not in err and "peft_config" not in err
    assert not [w for w in caught if "peft_config" in str(w.message)]
    assert diffusers_logging.get_verbosity() == verbosity


def test_importing_the_pipelines_drops_only_the_torchvision_notice_of_image_processors_nobody_uses():
    """diffusers' img2img module imports transformers' image processors, which tell the user to install
    torchvision; the style base has none, so that notice is dropped (and only that one)."""
    import os
    import subprocess
    import sys

    code = """
import logging
import smoke_video.pipelines.pipeline_smoke_video
from smoke_video.pipelines.style_library import _NoImageProcessorNotice, StableDiffusionImg2ImgPipeline
notice = "`CLIPImageProcessor` requires torchvision (not installed); falling back to `CLIPImageProcessorPil`"
keep = [_NoImageProcessorNotice().filter(logging.LogRecord("t", 30, "", 0, m, None, None)) for m in (notice, "other")]
print(StableDiffusionImg2ImgPipeline.__name__, keep)
"""
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "StableDiffusionImg2ImgPipeline [False, True]"
    assert "requires torchvision" not in done.stderr
