"""train_motion_control.py: 2 steps, the frozen base stays bit-identical, exact resume, G logged and re-evaluated."""

import json

import pytest
import torch

from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.train import motion_control_gain, train_motion_control, train_video
from smoke_video.train.validation import read_jsonl


SMALL = ["--num_validation_windows", 2, "--gain_windows", 4, "--gain_seeds", 0, "--validation_inference_steps", 2]


@pytest.fixture(scope="module")
def video_final(micro_dataset, image_unet_final, tmp_path_factory, run_script, quick):
    """train_video.py's final/ after 2 steps (whole U-Net trained, so the base is no longer the image U-Net)."""
    out = tmp_path_factory.mktemp("video_for_omcm")
    argv = ["--image_unet", image_unet_final, "--data", micro_dataset, "--output_dir", out, *quick]
    argv += ["--train_unet", "all", "--num_validation_windows", 2, "--validation_videos", 0]
    run_script(train_video, argv + ["--sampling_guidance_scale", 2.0])
    return out / "final"


@pytest.fixture(scope="module")
def omcm_run(micro_dataset, video_final, tmp_path_factory, run_script, quick):
    out = tmp_path_factory.mktemp("omcm")
    argv = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", out, *quick, *SMALL]
    run_script(train_motion_control, argv + ["--validation_videos", 2])
    return out


def test_omcm_alone_trains_and_the_base_is_bit_identical(omcm_run, video_final):
    base = MotionControlVideoPipeline.from_pretrained(video_final)
    trained = MotionControlVideoPipeline.from_pretrained(omcm_run / "final")
    for name in ("unet", "vae", "text_encoder"):
        before, after = getattr(base, name).state_dict(), getattr(trained, name).state_dict()
        assert all(torch.equal(after[k], v) for k, v in before.items()), name
    assert base.config.sampling_guidance_scale == trained.config.sampling_guidance_scale == 2.0  # kept from the base
    adapter = trained.motion_control_adapter
    assert adapter.config.condition == "psi_image" and adapter.config.zero_output_convs
    assert any(conv.weight.any() for conv in adapter.output_convs)  # no longer the zero start
    assert [r["step"] for r in read_jsonl(omcm_run / "train_log.jsonl")] == [1, 2]
    record = read_jsonl(omcm_run / "validation.jsonl")[-1]
    assert record["step"] == 2 and record["gain_windows"] == 4 and record["gain_seeds"] == 1
    assert 0.5 < record["motion_control_gain"] < 1.5 and record["gain_timesteps"] == [750, 850, 950]
    for key in ("motion_cosine", "motion_cosine_scale0", "motion_cosine_shuffled", "motion_cosine_ground_truth"):
        assert key in record, key
    for variant in ("own", "scale0", "shuffled", "ground_truth"):
        assert (omcm_run / record["videos"] / f"clip1_{variant}.mp4").is_file(), variant
    training = json.loads((omcm_run / "final" / "training.json").read_text())
    assert training["condition"] == "psi_image" and training["trained_parameters"]["unet"] == 0


def test_gain_reevaluation_of_saved_folders(video_final, omcm_run, micro_dataset, tmp_path):
    """The CLI re-evaluates a folder: exactly 1 before the OMCM trained (zero output convs), the logged value after."""
    argv = ["--data", micro_dataset, "--max_windows", 4, "--seeds", 0]
    before = motion_control_gain.main(["--pipeline", str(video_final), *map(str, argv)])
    assert before["motion_control_gain"] == 1.0 and before["output_change"] == 0.0
    out = tmp_path / "gain.json"
    after = motion_control_gain.main(["--pipeline", str(omcm_run / "final"), *map(str, argv), "--output", str(out)])
    logged = read_jsonl(omcm_run / "validation.jsonl")[-1]["motion_control_gain"]
    assert after["motion_control_gain"] == pytest.approx(logged, rel=1e-6)
    assert json.loads(out.read_text())["condition"] == "psi_image"


def test_resume_reproduces_the_uninterrupted_loss_sequence(
    micro_dataset, video_final, tmp_path, run_script, check_resume, quick
):
    """With the calibration's options: whole U-Net, v-prediction, 10x adapter lr, mid-block injection, EMA."""
    args = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", tmp_path, *quick, *SMALL]
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--validation_steps", 100, "--use_ema"]
    args += ["--validation_videos", 0, "--trainable", "all", "--prediction_type", "v_prediction"]
    args += ["--adapter_lr_multiplier", 10, "--motion_control_mid_block", "--prompt_dropout", 0.5]
    run_script(train_motion_control, args)
    assert len(check_resume(train_motion_control, args, tmp_path)) == 4
    pipe = MotionControlVideoPipeline.from_pretrained(tmp_path / "final")
    assert pipe.unet.config.motion_control_mid_block and pipe.scheduler.config.prediction_type == "v_prediction"
    lrs = [group["lr"] for group in torch.load(tmp_path / "checkpoint-2" / "optimizer.bin")["param_groups"]]
    assert lrs[0] == pytest.approx(10 * lrs[1])  # the OMCM's group runs at 10x the U-Net's


def test_sketch_condition_trains_a_one_channel_omcm(micro_dataset, video_final, tmp_path, run_script, quick):
    args = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", tmp_path, *quick, *SMALL]
    run_script(train_motion_control, args + ["--condition", "sketch", "--validation_videos", 0])
    pipe = MotionControlVideoPipeline.from_pretrained(tmp_path / "final")
    assert pipe.motion_control_adapter.config.condition == "sketch"
    assert pipe.motion_control_adapter.config.in_channels == 1
    assert "motion_control_gain" in read_jsonl(tmp_path / "validation.jsonl")[-1]


def test_bad_arguments(micro_dataset, video_final, tmp_path, run_script):
    args = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", tmp_path]
    with pytest.raises(ValueError, match="--prediction_type: expected the video model's 'epsilon'"):
        run_script(train_motion_control, args + ["--prediction_type", "v_prediction"])
    with pytest.raises(ValueError, match="--omcm_init pipeline: expected the folder's OMCM to take --condition"):
        run_script(train_motion_control, args + ["--omcm_init", "pipeline", "--condition", "sketch"])
    with pytest.raises(ValueError, match="--video_pipeline: expected a MotionControlVideoPipeline folder"):
        run_script(
            train_motion_control, ["--video_pipeline", tmp_path, "--data", micro_dataset, "--output_dir", tmp_path]
        )


def test_noise_prior_guide_and_motion_loss_are_trained_and_recorded(
    micro_dataset, video_final, tmp_path, run_script, quick
):
    """The video-model options land in the saved U-Net config, which the pipeline then samples with."""
    args = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", tmp_path, *quick, *SMALL]
    args += ["--trainable", "all", "--validation_videos", 1, "--noise_correlation", 0.5, "--first_frame_guide"]
    args += [
        "advected",
        "--guide_frames_per_unit",
        0.8,
        "--motion_loss_weight",
        2,
        "--motion_control_timestep_threshold",
        0,
        "--sampling_noise_correlation",
        0.7,
    ]
    run_script(train_motion_control, args)
    pipe = MotionControlVideoPipeline.from_pretrained(tmp_path / "final")
    config = pipe.unet.config
    assert (config.noise_correlation, config.first_frame_guide, config.guide_frames_per_unit) == (0.5, "advected", 0.8)
    assert config.motion_control_timestep_threshold == 0 and config.sampling_noise_correlation == 0.7
    training = json.loads((tmp_path / "final" / "training.json").read_text())
    assert training["motion_loss_weight"] == 2 and training["noise_correlation"] == 0.5
    assert training["first_frame_guide"] == {
        "guide": "advected",
        "frames_per_unit": 0.8,
        "physics": {},
        "residual": False,
    }
    record = read_jsonl(tmp_path / "validation.jsonl")[-1]
    assert "motion_control_gain" in record and "motion_cosine" in record  # validation videos ran with ψ given
    assert 0.0 < record["omcm_gain"] < 2.0  # G swaps the guide's ψ too; omcm_gain swaps the OMCM's image alone
    with pytest.raises(ValueError, match="psi: expected the stream function"):
        pipe("smoke", first_frame=torch.rand(3, 32, 32), psi_images=torch.rand(3, 32, 32), num_frames=2,
             num_inference_steps=1)  # fmt: skip


def test_bad_video_model_arguments(micro_dataset, video_final, tmp_path, run_script):
    args = ["--video_pipeline", video_final, "--data", micro_dataset, "--output_dir", tmp_path]
    with pytest.raises(ValueError, match=r"--noise_correlation: expected \[0, 1\), got 1.0"):
        run_script(train_motion_control, args + ["--noise_correlation", 1.0])
    with pytest.raises(ValueError, match=r"--sampling_noise_correlation: expected \[0, 1\), got 1.0"):
        run_script(train_motion_control, args + ["--sampling_noise_correlation", 1.0])
    with pytest.raises(ValueError, match="--motion_loss_weight: expected >= 0, got -1.0"):
        run_script(train_motion_control, args + ["--motion_loss_weight", -1])
    with pytest.raises(ValueError, match=r"--min_timestep: expected an integer in \[0, 500\)"):
        run_script(train_motion_control, args + ["--max_timestep", 500, "--min_timestep", 500])
    with pytest.raises(ValueError, match=r"--sampling_residual_scale: expected a number in \[0, 2.0\], got -1"):
        run_script(train_motion_control, args + ["--sampling_residual_scale", -1])
    with pytest.raises(ValueError, match="--sampling_residual_scale: expected a --residual_to_guide true U-Net"):
        run_script(train_motion_control, args + ["--sampling_residual_scale", 0.5])
    with pytest.raises(ValueError, match=r"--sampling_num_inference_steps: expected an integer in \[1, 1000\], got 0"):
        run_script(train_motion_control, args + ["--sampling_num_inference_steps", 0])
    with pytest.raises(ValueError, match="--min_timestep: train_motion_control draws its timesteps with"):
        run_script(train_motion_control, args + ["--min_timestep", 900])
