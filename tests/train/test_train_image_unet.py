"""train_image_unet.py: 2 steps, the frozen text encoder and autoencoder stay bit-identical, exact resume, SD layout."""

import json
import shutil

import pytest
import torch
from diffusers import AutoencoderKL, StableDiffusionPipeline, UNet2DConditionModel

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.train import train_image_unet
from smoke_video.train.validation import read_jsonl


def test_final_is_an_sd15_layout_folder_with_frozen_text_encoder_and_vae(image_unet_final, trained_autoencoders):
    out = image_unet_final.parent
    assert {p.name for p in image_unet_final.iterdir()} >= {"unet", "vae", "text_encoder", "tokenizer", "scheduler"}
    pipe = StableDiffusionPipeline.from_pretrained(image_unet_final, safety_checker=None)
    # The text encoder is the preset's seeded random CLIP, unchanged by training; the VAE is the given one.
    expected = SmokeVideoPipeline.from_preset("tiny", seed=0).text_encoder
    saved = pipe.text_encoder.state_dict()
    assert all(torch.equal(saved[k], v) for k, v in expected.state_dict().items())
    vae = AutoencoderKL.from_pretrained(trained_autoencoders["video_frame"]).state_dict()
    assert all(torch.equal(pipe.vae.state_dict()[k], v) for k, v in vae.items())
    assert pipe.unet.config.cross_attention_dim == pipe.text_encoder.config.hidden_size
    assert [r["step"] for r in read_jsonl(out / "train_log.jsonl")] == [1, 2]
    record = read_jsonl(out / "validation.jsonl")[-1]
    assert record["step"] == 2 and record["val_loss_t500"] > 0 and (out / record["images"] / "sample_0.png").is_file()
    assert json.loads((image_unet_final / "training.json").read_text())["steps"] == 2
    # The folder is what an SD1.5 folder is to the video pipeline: its U-Net loads as an image U-Net.
    assert isinstance(UNet2DConditionModel.from_pretrained(image_unet_final, subfolder="unet"), UNet2DConditionModel)
    pipe.set_progress_bar_config(disable=True)
    image = pipe("white smoke, black background", num_inference_steps=2, height=32, width=32, output_type="pt").images
    assert image.shape == (1, 3, 32, 32) and torch.isfinite(image).all()


def test_prompts_condition_the_unet(image_unet_final):
    """Different prompts give different predictions (the conditioning path is live), same prompt the same."""
    pipe = StableDiffusionPipeline.from_pretrained(image_unet_final, safety_checker=None)
    tokens = pipe.tokenizer(["white smoke", "red smoke, blue background"], padding="max_length", return_tensors="pt")
    with torch.no_grad():
        embeds = pipe.text_encoder(tokens.input_ids)[0]
        x = torch.randn(1, 4, 4, 4).expand(2, -1, -1, -1)
        pred = pipe.unet(x, torch.tensor([500, 500]), encoder_hidden_states=embeds).sample
    assert (pred[0] - pred[1]).abs().max() > 1e-5


def test_resume_reproduces_the_uninterrupted_loss_sequence(
    micro_dataset, trained_autoencoders, tmp_path, run_script, quick
):
    args = ["--vae", trained_autoencoders["video_frame"], "--data", micro_dataset, "--output_dir", tmp_path, *quick]
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--num_validation_samples", 2]
    args += ["--num_validation_images", 0, "--no-cache_latents", "--prompt_dropout", 0.5]
    run_script(train_image_unet, args)
    full = read_jsonl(tmp_path / "train_log.jsonl")
    shutil.rmtree(tmp_path / "checkpoint-4")
    shutil.rmtree(tmp_path / "final")
    run_script(train_image_unet, args + ["--resume_from_checkpoint", str(tmp_path / "checkpoint-2")])
    resumed = read_jsonl(tmp_path / "train_log.jsonl")
    assert [r["step"] for r in resumed] == [1, 2, 3, 4]
    for a, b in zip(full, resumed):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-5), a["step"]
