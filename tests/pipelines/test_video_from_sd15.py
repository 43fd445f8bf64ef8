"""`MotionControlVideoPipeline.from_sd15`: tiny folders in the SD1.5 and AnimateDiff layouts plug in as the base."""

import json

import pytest
import torch
from diffusers import DDIMScheduler, PNDMScheduler

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.models.unet_motion_control import UNetMotionControlModel
from smoke_video.pipelines.components import build_stage_components, build_video_base
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """An SD1.5-layout folder (unet/vae/text_encoder/tokenizer/scheduler) and an AnimateDiff adapter folder."""
    root = tmp_path_factory.mktemp("weights")
    unet2d, motion_adapter = build_video_base("tiny", seed=3)
    parts = {**build_stage_components("video", "tiny", seed=3), "unet2d": unet2d, "motion_adapter": motion_adapter}
    sd = root / "sd15"
    parts["unet2d"].save_pretrained(sd / "unet")
    parts["vae"].save_pretrained(sd / "vae")
    parts["text_encoder"].save_pretrained(sd / "text_encoder")
    parts["tokenizer"].save_pretrained(sd / "tokenizer")
    # SD1.5 ships a PNDM scheduler config; from_sd15 must turn it into DDIM.
    PNDMScheduler(
        beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", skip_prk_steps=True
    ).save_pretrained(sd / "scheduler")
    (sd / "model_index.json").write_text(json.dumps({"_class_name": "StableDiffusionPipeline"}))
    parts["motion_adapter"].save_pretrained(root / "motion_adapter")
    parts["motion_control_adapter"].save_pretrained(root / "omcm")
    return sd, root / "motion_adapter", root / "omcm", parts


def test_from_sd15_composes_the_base_weights(folders):
    sd, motion_path, _, parts = folders
    pipe = MotionControlVideoPipeline.from_sd15(sd, motion_path, omcm_config={"num_res_blocks": 1})
    unet, unet2d, motion = pipe.unet, parts["unet2d"], parts["motion_adapter"]
    assert isinstance(unet, UNetMotionControlModel) and unet.config.in_channels == 9
    # Spatial layers come from the image U-Net, temporal layers from the motion adapter, condition channels are 0.
    assert torch.equal(unet.down_blocks[0].resnets[0].conv1.weight, unet2d.down_blocks[0].resnets[0].conv1.weight)
    assert torch.equal(
        unet.up_blocks[1].attentions[0].proj_in.weight, unet2d.up_blocks[1].attentions[0].proj_in.weight
    )
    mm, ref = unet.down_blocks[1].motion_modules[0], motion.down_blocks[1].motion_modules[0]
    assert torch.equal(mm.proj_in.weight, ref.proj_in.weight)
    assert torch.equal(unet.conv_in.weight[:, :4], unet2d.conv_in.weight) and not unet.conv_in.weight[:, 4:].any()
    assert isinstance(pipe.scheduler, DDIMScheduler) and pipe.scheduler.config.timestep_spacing == "linspace"
    assert pipe.scheduler.config.beta_schedule == "linear"
    assert isinstance(pipe.motion_control_adapter, MotionControlAdapter)
    assert pipe.motion_control_adapter.config.channels == list(unet2d.config.block_out_channels)
    assert pipe.motion_control_adapter.config.downscale_factor == pipe.vae_scale_factor == 8
    for a, b in zip(pipe.text_encoder.parameters(), parts["text_encoder"].parameters()):
        assert torch.equal(a, b)

    pipe.set_progress_bar_config(disable=True)
    video = pipe(
        "white smoke",
        torch.rand(1, 3, 32, 32),
        torch.rand(1, 3, 2, 32, 32),
        num_frames=2,
        num_inference_steps=2,
        generator=torch.Generator().manual_seed(0),
        output_type="np",
    ).frames
    assert video.shape == (1, 2, 32, 32, 3)


def test_from_sd15_loads_a_trained_omcm(folders):
    sd, motion_path, omcm_path, parts = folders
    pipe = MotionControlVideoPipeline.from_sd15(sd, motion_path, motion_control_adapter_path=omcm_path)
    for a, b in zip(pipe.motion_control_adapter.parameters(), parts["motion_control_adapter"].parameters()):
        assert torch.equal(a, b)
    assert pipe.unet.config.motion_control_timestep_threshold == 700


def test_from_sd15_missing_folder_fails_loudly(folders, tmp_path):
    _, motion_path, _, _ = folders
    with pytest.raises(OSError):
        MotionControlVideoPipeline.from_sd15(tmp_path / "nowhere", motion_path)
