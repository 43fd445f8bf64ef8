"""train_video.py: 2 steps, the frozen image U-Net stays bit-identical, exact resume, final/ is the stage pipeline."""

import json
import shutil

import pytest
import torch
from diffusers import UNet2DConditionModel

from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.train import train_video
from smoke_video.train.validation import read_jsonl
from smoke_video.train.video_batch import encode_video_batch


VIDEO_QUICK = ["--num_validation_windows", 4, "--validation_videos", 1, "--validation_inference_steps", 2]


@pytest.fixture(scope="module")
def video_run(micro_dataset, image_unet_final, tmp_path_factory, run_script, quick):
    out = tmp_path_factory.mktemp("video")
    argv = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", out, *quick, *VIDEO_QUICK]
    run_script(train_video, argv + ["--train_unet", "motion"])
    return out


def test_final_is_a_video_pipeline_with_a_zero_omcm(video_run, micro_dataset):
    final = video_run / "final"
    pipe = MotionControlVideoPipeline.from_pretrained(final)
    assert pipe.config.sampling_guidance_scale == 7.5  # none recorded: diffusers' text guidance
    assert pipe.motion_control_adapter.config.zero_output_convs
    assert pipe.motion_control_adapter.config.condition == "psi_image"
    features = pipe.motion_control_adapter(torch.rand(1, 3, 2, 32, 32))
    assert all(not f.any() for f in features)  # untrained OMCM: exactly no motion control yet
    assert [r["step"] for r in read_jsonl(video_run / "train_log.jsonl")] == [1, 2]
    record = read_jsonl(video_run / "validation.jsonl")[-1]
    assert record["step"] == 2 and record["val_loss"] > 0 and set(record["val_loss_per_timestep"]) >= {"100", "900"}
    assert record["validation_videos"] == 1 and "frame0_psnr" in record and "motion_cosine_ground_truth" in record
    assert (video_run / record["videos"] / "clip0_own.mp4").is_file()
    training = json.loads((final / "training.json").read_text())
    assert training["steps"] == 2 and training["prediction_type"] == "epsilon"
    pipe.set_progress_bar_config(disable=True)
    video = pipe(
        "white smoke",
        first_frame=torch.rand(1, 3, 32, 32),
        psi_images=torch.rand(1, 3, 32, 32),
        num_frames=4,
        num_inference_steps=2,
        output_type="pt",
    ).frames
    assert video.shape == (1, 4, 3, 32, 32) and torch.isfinite(video).all()


def test_only_the_motion_modules_trained_and_the_image_unet_is_bit_identical(video_run, image_unet_final):
    pipe = MotionControlVideoPipeline.from_pretrained(video_run / "final")
    image = UNet2DConditionModel.from_pretrained(image_unet_final, subfolder="unet").state_dict()
    video = pipe.unet.state_dict()
    for key, value in image.items():
        if key == "conv_in.weight":
            assert torch.equal(video[key][:, :4], value) and not video[key][:, 4:].any()  # PIA: zero new channels
        else:
            assert torch.equal(video[key], value), key
    motion = [k for k in video if "motion_modules" in k]
    assert motion and any("proj_out" in k and video[k].any() for k in motion)  # zero-initialised, then trained


def test_resume_reproduces_the_uninterrupted_loss_sequence(
    micro_dataset, image_unet_final, tmp_path, run_script, check_resume, quick
):
    args = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", tmp_path, *quick]
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--validation_steps", 100]
    args += ["--num_validation_windows", 2, "--validation_videos", 0, "--prompt_dropout", 0.5, "--train_unet", "all"]
    run_script(train_video, args)
    assert len(check_resume(train_video, args, tmp_path)) == 4


def test_a_frozen_base_cannot_switch_its_prediction_type(micro_dataset, image_unet_final, tmp_path, run_script):
    args = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", tmp_path]
    with pytest.raises(ValueError, match="--prediction_type: expected the base's 'epsilon'"):
        run_script(train_video, args + ["--prediction_type", "v_prediction", "--train_unet", "motion"])
    with pytest.raises(ValueError, match="--image_unet: expected a folder with unet/"):
        run_script(train_video, ["--image_unet", tmp_path, "--data", micro_dataset, "--output_dir", tmp_path])
    with pytest.raises(ValueError, match="--zero_init_output: expected --train_unet all"):
        run_script(train_video, args + ["--zero_init_output"])
    with pytest.raises(ValueError, match=r"--mirror_probability: expected a probability in \[0, 1\], got 1.5"):
        run_script(train_video, args + ["--mirror_probability", 1.5])


def test_noise_prior_advected_guide_and_motion_loss_resume_exactly_and_are_recorded(
    micro_dataset, image_unet_final, tmp_path, run_script, check_resume, quick
):
    """The recipe's video options (and mirrored clips, drawn from the RNG a resume restores); the guide's
    frames-per-unit scale is measured on the train clips when not given."""
    args = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", tmp_path, *quick]
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--validation_steps", 100, "--train_unet", "all"]
    args += ["--num_validation_windows", 2, "--validation_videos", 1, "--validation_inference_steps", 2]
    args += ["--noise_correlation", 0.9, "--first_frame_guide", "advected", "--motion_loss_weight", 1.0]
    args += ["--mirror_probability", 0.5]
    run_script(train_video, args)
    config = MotionControlVideoPipeline.from_pretrained(tmp_path / "final").unet.config
    assert config.noise_correlation == 0.9 and config.first_frame_guide == "advected"
    assert 0.05 < config.guide_frames_per_unit < 20.0  # measured: optical flow of the clips vs their ψ's flow
    assert len(check_resume(train_video, args, tmp_path)) == 4
    assert "motion_cosine" in read_jsonl(tmp_path / "validation.jsonl")[-1]


def test_a_physics_guided_run_records_its_sampling_defaults_and_caches_each_clips_guide(
    micro_dataset, image_unet_final, tmp_path, run_script, quick
):
    out = tmp_path / "physics"
    argv = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", out, *quick]
    argv += ["--num_validation_windows", 2, "--validation_videos", 0, "--train_unet", "all"]
    argv += ["--first_frame_guide", "physics", "--physics_buoyancy", 0.03, "--noise_correlation", 0.5]
    argv += ["--noise_warp", "true", "--sampling_strength", 0.4, "--max_timestep", 500, "--guide_dropout", 0.5]
    argv += ["--min_timestep", 100, "--sampling_num_inference_steps", 1, "--sampling_residual_scale", 0.6]
    argv += ["--residual_to_guide", "true", "--prediction_type", "sample", "--zero_init_output"]
    argv += ["--timestep_spacing", "trailing"]
    run_script(train_video, argv)
    trained = MotionControlVideoPipeline.from_pretrained(out / "final")
    config = trained.unet.config
    assert trained.scheduler.config.prediction_type == "sample"
    assert trained.scheduler.config.timestep_spacing == "trailing"
    assert 0.0 < trained.unet.conv_out.weight.abs().max() < 1e-2  # started from zero, moved by the steps
    assert config.first_frame_guide == "physics" and config.noise_warp is True and config.sampling_strength == 0.4
    assert config.residual_to_guide is True
    assert config.sampling_num_inference_steps == 1 and config.sampling_residual_scale == 0.6
    assert config.physics_guide["buoyancy"] == 0.03 and config.physics_guide["steps_per_frame"] >= 1
    cached = sorted((out / "physics_guide").glob("*/*.npy"))
    assert cached, "each clip's physics guide is simulated once and kept"
    stamps = [p.stat().st_mtime_ns for p in cached]
    shutil.rmtree(out / "final")
    run_script(train_video, argv + ["--resume_from_checkpoint", "latest"])
    assert [p.stat().st_mtime_ns for p in cached] == stamps  # read back, not simulated again


def test_a_warm_start_fine_tunes_a_trained_video_unet_on_another_guide(
    video_run, micro_dataset, image_unet_final, tmp_path, run_script, quick
):
    trained = MotionControlVideoPipeline.from_pretrained(video_run / "final").unet
    argv = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", tmp_path / "warm", *quick]
    argv += ["--num_validation_windows", 2, "--validation_videos", 0, "--train_unet", "all", "--learning_rate", 1e-12]
    argv += ["--init_video_unet", video_run / "final", "--first_frame_guide", "physics", "--physics_emission", 0.2]
    run_script(train_video, argv)
    warm = MotionControlVideoPipeline.from_pretrained(tmp_path / "warm" / "final").unet
    assert warm.config.first_frame_guide == "physics" and warm.config.physics_guide["emission"] == 0.2
    trained_weights = trained.state_dict()
    for key, value in warm.state_dict().items():  # lr ~ 0: the trained weights, not a new model's (Adam moves >1e-5)
        assert torch.allclose(value, trained_weights[key], atol=1e-8), key
    with pytest.raises(ValueError, match="--init_video_unet: expected a folder with a video U-Net in unet/"):
        run_script(train_video, argv[:-6] + ["--init_video_unet", tmp_path, "--output_dir", tmp_path / "bad"])


def test_a_residual_batch_is_each_clips_latents_minus_its_guides(video_run):
    pipe = MotionControlVideoPipeline.from_pretrained(video_run / "final")
    g = torch.Generator().manual_seed(0)
    batch = {
        "video": torch.rand(2, 4, 3, 32, 32, generator=g) * 2 - 1,
        "psi": torch.rand(2, 4, 1, 32, 32, generator=g),
        "prompt": ["red smoke", "grey smoke"],
    }
    keys = {"guide": "advected", "frames_per_unit": 1.0}
    plain = encode_video_batch(batch, pipe.vae, pipe.tokenizer, pipe.text_encoder, **keys)
    residual = encode_video_batch(batch, pipe.vae, pipe.tokenizer, pipe.text_encoder, residual=True, **keys)
    assert torch.allclose(residual.latents, plain.latents - plain.first_frame_latents, atol=1e-6)
    assert residual.latents[:, :, 0].abs().max() < 1e-5  # the guide's frame 0 is the first frame
    assert residual.latents[:, :, 1:].abs().max() > 1e-3
    static = encode_video_batch(batch, pipe.vae, pipe.tokenizer, pipe.text_encoder, residual=True)
    assert torch.allclose(static.latents, plain.latents - plain.latents[:, :, :1], atol=1e-6)
