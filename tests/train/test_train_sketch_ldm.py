"""train_stream_ldm.py / train_first_frame_ldm.py: both run 2 steps, frozen autoencoders stay bit-identical, exact resume, final/ loads."""

import json

import pytest
import torch
from diffusers import AutoencoderKL, UNet2DModel

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.pipelines.pipeline_sketch_ldm import SketchToFirstFramePipeline, SketchToStreamPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.train import sketch_ldm_stage, train_first_frame_ldm, train_stream_ldm
from smoke_video.train.validation import read_jsonl


INPUTS = {"stream": ("psi", "sketch"), "first_frame": ("frame", "masked_sketch")}
SCRIPTS = {"stream": train_stream_ldm, "first_frame": train_first_frame_ldm}
QUICK_VAL = ["--num_validation_samples", 2, "--validation_inference_steps", 2, "--num_validation_images", 1]


def argv(task, trained_autoencoders, micro_dataset, out, quick):
    vae, cond_vae = INPUTS[task]
    return [
        *["--vae", trained_autoencoders[vae], "--cond_vae", trained_autoencoders[cond_vae]],
        *["--data", micro_dataset, "--output_dir", out, *quick, *QUICK_VAL],
    ]


@pytest.mark.parametrize("task", ["stream", "first_frame"])
def test_two_steps_frozen_autoencoders_and_the_final_pipeline(
    task, trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    vae_name, cond_name = INPUTS[task]
    before = {n: AutoencoderKL.from_pretrained(trained_autoencoders[n]).state_dict() for n in (vae_name, cond_name)}
    extra = ["--prediction_type", "v_prediction"]
    extra += [] if task == "stream" else ["--no-cache_latents", "--sampling_guidance_scale", 2.5]
    extra += [] if task == "stream" else ["--sampling_num_inference_steps", 3]
    run_script(SCRIPTS[task], argv(task, trained_autoencoders, micro_dataset, tmp_path, quick) + extra)

    cls = SketchToStreamPipeline if task == "stream" else SketchToFirstFramePipeline
    pipe = cls.from_pretrained(tmp_path / "final")
    assert [r["step"] for r in read_jsonl(tmp_path / "train_log.jsonl")] == [1, 2]
    record = read_jsonl(tmp_path / "validation.jsonl")[-1]
    if task == "stream":
        assert {"psi_pearson", "velocity_cosine"} <= set(record)
        assert (
            pipe.scheduler.config.prediction_type == "v_prediction" and type(pipe.vae) is StreamFunctionAutoencoderKL
        )
    else:
        assert "psnr" in record
        assert pipe.config.sampling_guidance_scale == 2.5  # recorded in model_index.json, the call's default
        assert pipe.config.sampling_num_inference_steps == 3
        assert json.loads((tmp_path / "train_config.json").read_text())["validation_guidance_scale"] == 2.5
    assert (tmp_path / record["images"] / "sample_0.png").is_file()
    training = json.loads((tmp_path / "final" / "training.json").read_text())
    assert training["steps"] == 2 and training["final_metrics"]["step"] == 2
    # The autoencoders went into final/ unchanged (frozen), bit for bit.
    for folder, name in (("vae", vae_name), ("cond_vae", cond_name)):
        saved = getattr(pipe, folder).state_dict()
        assert all(torch.equal(saved[k], v) for k, v in before[name].items()), folder
    # The trained U-Net moved away from its initialisation (seed 0) and runs at the data's size by default.
    torch.manual_seed(0)
    init = UNet2DModel.from_config(pipe.unet.config).state_dict()
    assert any(not torch.equal(init[k], v) for k, v in pipe.unet.state_dict().items())
    assert all(init[k].shape == v.shape for k, v in pipe.unet.state_dict().items())
    assert pipe.default_size == (32, 32)
    pipe.set_progress_bar_config(disable=True)
    sketch = torch.zeros(1, 1, 32, 32)
    sketch[:, :, 10:12, 4:28] = 1.0
    text = (
        {} if task == "stream" else {"prompt": "thick red smoke, white background"}
    )  # the first frame takes a prompt
    out = pipe(sketch, num_inference_steps=2, generator=torch.Generator().manual_seed(0), output_type="pt", **text)
    assert torch.isfinite(out.psi if task == "stream" else out.images).all()
    # The combined pipeline takes the stage from its folder.
    stage = "stream" if task == "stream" else "first_frame"
    combined = SmokeVideoPipeline.from_config({"pretrained": {stage: str(tmp_path / "final")}})
    prefix = "psi_" if task == "stream" else "frame_"
    loaded = getattr(combined, prefix + "unet").state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in pipe.unet.state_dict().items())
    assert combined.config.first_frame_guidance_scale == (1.0 if task == "stream" else 2.5)


def test_resume_reproduces_the_uninterrupted_loss_sequence(
    trained_autoencoders, micro_dataset, tmp_path, run_script, check_resume, quick
):
    args = argv("stream", trained_autoencoders, micro_dataset, tmp_path, quick)
    args += ["--max_train_steps", 5, "--checkpoints_total_limit", 3, "--use_ema", "--validation_steps", 3]
    run_script(train_stream_ldm, args)
    validations = read_jsonl(tmp_path / "validation.jsonl")
    assert [r["step"] for r in validations] == [3, 5]
    assert len(check_resume(train_stream_ldm, args, tmp_path)) == 5
    again = read_jsonl(tmp_path / "validation.jsonl")
    assert [r["step"] for r in again] == [3, 5]  # the step-3 validation was not repeated or lost
    assert again[1]["psi_pearson"] == pytest.approx(validations[1]["psi_pearson"], rel=1e-4, abs=1e-6)


def test_sampling_guidance_and_what_it_needs(trained_autoencoders, micro_dataset, tmp_path, run_script, quick):
    stream = argv("stream", trained_autoencoders, micro_dataset, tmp_path, quick)
    with pytest.raises(ValueError, match="--sampling_guidance_scale: expected --condition_dropout > 0"):
        run_script(train_stream_ldm, [*stream, "--sampling_guidance_scale", 2])  # never saw a blank sketch
    with pytest.raises(ValueError, match="--condition_dropout: expected 0 <= p < 1, got 1.0"):
        run_script(train_stream_ldm, [*stream, "--condition_dropout", 1])
    with pytest.raises(SystemExit):  # a flag of the first-frame stage only
        run_script(train_stream_ldm, [*stream, "--sampling_num_inference_steps", 100])
    vae, cond_vae = (str(trained_autoencoders[n]) for n in INPUTS["first_frame"])
    plain = ["--vae", vae, "--cond_vae", cond_vae, "--data", str(micro_dataset)]
    plain += ["--output_dir", str(tmp_path)]
    assert train_first_frame_ldm.parse_args(plain).validation_inference_steps == 25
    stepped = train_first_frame_ldm.parse_args([*plain, "--sampling_num_inference_steps", "7"])
    assert stepped.validation_inference_steps == 7  # validation samples as the saved pipeline will
    first_frame = argv("first_frame", trained_autoencoders, micro_dataset, tmp_path, quick)
    with pytest.raises(ValueError, match="--validation_guidance_scale: expected a finite number >= 0"):
        run_script(train_first_frame_ldm, [*first_frame, "--validation_guidance_scale", -1])
    with pytest.raises(SystemExit):  # a flag of the stream stage only
        run_script(train_first_frame_ldm, [*first_frame, "--condition_dropout", 0.1])


def test_condition_dropout_trains_the_blank_sketch_and_records_the_sketch_guidance(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    args = argv("stream", trained_autoencoders, micro_dataset, tmp_path, quick)
    args += ["--condition_dropout", 0.5, "--sampling_guidance_scale", 2.0]
    run_script(train_stream_ldm, args)
    pipe = SketchToStreamPipeline.from_pretrained(tmp_path / "final")
    assert pipe.config.sampling_guidance_scale == 2.0
    assert json.loads((tmp_path / "train_config.json").read_text())["validation_guidance_scale"] == 2.0
    combined = SmokeVideoPipeline.from_config({"pretrained": {"stream": str(tmp_path / "final")}})
    assert combined.config.psi_guidance_scale == 2.0 and combined.stream_pipeline.config.sampling_guidance_scale == 2.0
    # The dropped rows are the blank sketch's latent, encoded as the pipeline encodes a sketch.
    blank = train_stream_ldm.blank_condition_latent(pipe.cond_vae, 32, 32, torch.device("cpu"))
    assert torch.allclose(blank, pipe.encode_condition(torch.zeros(1, 1, 32, 32)), atol=1e-6)
    cond = torch.randn(400, *blank.shape[1:])
    torch.manual_seed(0)
    dropped = sketch_ldm_stage.drop_rows(cond, blank, 0.25)
    is_blank = (dropped == blank).flatten(1).all(1)
    assert 60 < int(is_blank.sum()) < 140 and torch.equal(dropped[~is_blank], cond[~is_blank])
    assert sketch_ldm_stage.drop_rows(cond, blank, 0.0) is cond
    ids, empty = torch.arange(400 * 3).view(400, 3), torch.full((1, 3), -1)  # the first frame's prompt token ids
    torch.manual_seed(0)
    dropped_ids = sketch_ldm_stage.drop_rows(ids, empty, 0.25)
    is_empty = (dropped_ids == empty).all(1)
    assert torch.equal(is_empty, is_blank) and torch.equal(dropped_ids[~is_empty], ids[~is_empty])  # one RNG rule


def test_stream_needs_a_stream_function_autoencoder(trained_autoencoders, micro_dataset, tmp_path, run_script, quick):
    args = argv("stream", trained_autoencoders, micro_dataset, tmp_path, quick)
    args[args.index("--vae") + 1] = trained_autoencoders["frame"]
    with pytest.raises(ValueError, match="--vae: expected a StreamFunctionAutoencoderKL folder"):
        run_script(train_stream_ldm, args)
