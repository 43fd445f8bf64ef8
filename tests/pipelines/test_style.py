"""The LoRA style step: a tiny random SD img2img pipeline (`tiny_img2img`, tests/conftest.py) and a tiny peft LoRA
saved in diffusers' format."""

import pytest
import torch
from diffusers import DDIMScheduler, StableDiffusionImg2ImgPipeline
from peft import LoraConfig
from peft.utils import get_peft_model_state_dict

from smoke_video.pipelines.style import LoRAStyleStep, img2img_timesteps, one_step_timestep


@pytest.fixture(scope="module")
def lora_dir(tmp_path_factory, tiny_img2img):
    """A random (non-zero) LoRA on the U-Net's attention projections, saved with `save_lora_weights`."""
    unet = tiny_img2img().unet
    torch.manual_seed(1)
    unet.add_adapter(
        LoraConfig(r=4, lora_alpha=4, target_modules=["to_q", "to_k", "to_v", "to_out.0"], init_lora_weights=False)
    )
    path = tmp_path_factory.mktemp("lora")
    StableDiffusionImg2ImgPipeline.save_lora_weights(path, unet_lora_layers=get_peft_model_state_dict(unet))
    return path


def frame() -> torch.Tensor:
    torch.manual_seed(3)
    return torch.rand(1, 3, 16, 16)  # (B, 3, H, W) in [0, 1]


def run(step: LoRAStyleStep) -> torch.Tensor:
    return step(frame(), "white smoke", generator=torch.Generator().manual_seed(0))


def test_style_step_output_and_determinism(tiny_img2img):
    step = LoRAStyleStep(tiny_img2img(), strength=0.6, num_inference_steps=2)
    out = run(step)
    assert out.shape == (1, 3, 16, 16)
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    assert torch.equal(out, run(step))


def test_loading_the_lora_changes_the_output(lora_dir, tiny_img2img):
    base = run(LoRAStyleStep(tiny_img2img(), strength=0.6, num_inference_steps=2))
    styled_step = LoRAStyleStep.from_lora(tiny_img2img(), lora_dir, strength=0.6, num_inference_steps=2)
    assert styled_step.adapter_name == "style"
    styled = run(styled_step)
    assert (styled - base).abs().max() > 1e-3
    # lora_scale = 0 switches the LoRA off again: the base output comes back.
    styled_step.lora_scale = 0.0
    assert torch.allclose(run(styled_step), base, atol=1e-5)


def test_strength_matters(lora_dir, tiny_img2img):
    step = LoRAStyleStep.from_lora(
        tiny_img2img(), lora_dir / "pytorch_lora_weights.safetensors", num_inference_steps=4
    )
    step.strength = 0.25
    weak = run(step)
    step.strength = 1.0
    strong = run(step)
    assert (weak - strong).abs().max() > 1e-3
    # Less re-noising keeps the frame closer to the input.
    assert (weak - frame()).abs().mean() < (strong - frame()).abs().mean()


def test_style_step_rejects_bad_inputs(tmp_path, tiny_img2img):
    with pytest.raises(ValueError, match="strength"):
        LoRAStyleStep(tiny_img2img(), strength=0.0)
    with pytest.raises(ValueError, match="LoRA support"):
        LoRAStyleStep(object())
    with pytest.raises(ValueError, match="local LoRA folder or file"):
        LoRAStyleStep.from_lora(tiny_img2img(), tmp_path / "missing")
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        LoRAStyleStep(tiny_img2img())(torch.rand(3, 16, 16), "smoke")


def test_the_img2img_timesteps_are_diffusers_own_and_trailing_starts_at_strength_times_t(tiny_img2img):
    pipe = tiny_img2img()
    scheduler = DDIMScheduler.from_config(pipe.scheduler.config, timestep_spacing="trailing")
    assert img2img_timesteps(scheduler, 50, 0.02) == [19] and one_step_timestep(scheduler, 10, 0.1) == 99
    leading = DDIMScheduler.from_config(pipe.scheduler.config, timestep_spacing="leading")
    assert img2img_timesteps(leading, 3, 0.34) == [1]  # why a one-step style needs trailing
    with pytest.raises(ValueError, match=r"expected one img2img step at strength 0.04 of 50, got \[39, 19\]"):
        one_step_timestep(scheduler, 50, 0.04)
    pipe.scheduler.set_timesteps(7)
    img2img_timesteps(pipe.scheduler, 50, 0.5)
    assert len(pipe.scheduler.timesteps) == 7  # the pipeline's own scheduler is left alone


def test_a_one_step_style_runs_its_one_step_on_its_own_spacing_and_restores_the_pipelines(tiny_img2img):
    pipe = tiny_img2img()
    original = pipe.scheduler
    seen = []
    forward = pipe.unet.forward

    def spy(sample, timestep, *args, **kwargs):
        seen.append(int(timestep))
        return forward(sample, timestep, *args, **kwargs)

    pipe.unet.forward = spy
    step = LoRAStyleStep(pipe, strength=0.02, num_inference_steps=50, timestep_spacing="trailing")
    out = run(step)
    assert seen == [19] and out.shape == (1, 3, 16, 16)
    assert pipe.scheduler is original and original.config.timestep_spacing != "trailing"
    with pytest.raises(ValueError, match=r"expected timestep_spacing in \(None, 'linspace', 'leading', 'trailing'\)"):
        LoRAStyleStep(pipe, timestep_spacing="sideways")
    with pytest.raises(ValueError, match=r"expected num_inference_steps x strength >= 1 .* got 20 x 0.02"):
        LoRAStyleStep(pipe, strength=0.02, num_inference_steps=20)
