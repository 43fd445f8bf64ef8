"""train_first_frame_ldm.py: the prompt reaches the U-Net through the stage's own text encoder."""

import json
import shutil

import pytest
import torch

from smoke_video.pipelines.components import build_first_frame_text_encoder
from smoke_video.pipelines.pipeline_sketch_ldm import SketchToFirstFramePipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.train import sketch_ldm_data, train_first_frame_ldm
from smoke_video.train.validation import read_jsonl


QUICK_VAL = ["--num_validation_samples", 2, "--validation_inference_steps", 2, "--num_validation_images", 1]


def argv(trained_autoencoders, micro_dataset, out, quick):
    return [
        *["--vae", trained_autoencoders["frame"]],
        *["--cond_vae", trained_autoencoders["masked_sketch"], "--data", micro_dataset, "--output_dir", out],
        *quick,
        *QUICK_VAL,
    ]


def _equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _masked_sketch() -> torch.Tensor:
    sketch = torch.zeros(1, 1, 32, 32)
    sketch[:, :, 10:12, 4:28] = 1.0
    return sketch


def test_two_steps_train_the_text_encoder_with_the_unet_and_the_folder_loads(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    run_script(train_first_frame_ldm, argv(trained_autoencoders, micro_dataset, tmp_path, quick))
    pipe = SketchToFirstFramePipeline.from_pretrained(tmp_path / "final")
    assert [r["step"] for r in read_jsonl(tmp_path / "train_log.jsonl")] == [1, 2]
    record = read_jsonl(tmp_path / "validation.jsonl")[-1]
    assert {"psnr", "mean_colour_error"} <= set(record)
    assert json.loads((tmp_path / "final" / "training.json").read_text())["args"]["prompt_dropout"] == 0.1
    init, _ = build_first_frame_text_encoder("tiny", seed=0)
    assert not _equal(pipe.text_encoder, init)  # trained jointly (default)
    assert pipe.text_encoder.config.projection_dim == pipe.unet.time_embedding.linear_2.out_features
    assert pipe.unet.config.class_embed_type == "identity"
    pipe.set_progress_bar_config(disable=True)
    kwargs = {"num_inference_steps": 2, "output_type": "pt"}
    red = pipe(
        _masked_sketch(), "thick red smoke, white background", generator=torch.Generator().manual_seed(0), **kwargs
    )
    blue = pipe(
        _masked_sketch(), "thin blue smoke, black background", generator=torch.Generator().manual_seed(0), **kwargs
    )
    assert (red.images - blue.images).abs().max() > 1e-4
    # The combined pipeline takes the whole stage, text encoder and tokenizer included.
    combined = SmokeVideoPipeline.from_config({"pretrained": {"first_frame": str(tmp_path / "final")}})
    assert _equal(combined.frame_text_encoder, pipe.text_encoder) and _equal(combined.frame_unet, pipe.unet)
    assert combined.frame_tokenizer("red smoke").input_ids == pipe.tokenizer("red smoke").input_ids


def test_a_frozen_text_encoder_stays_bit_identical(trained_autoencoders, micro_dataset, tmp_path, run_script, quick):
    args = argv(trained_autoencoders, micro_dataset, tmp_path, quick)
    run_script(train_first_frame_ldm, args + ["--freeze_text_encoder", "--no-cache_latents", "--prompt_dropout", 0.5])
    pipe = SketchToFirstFramePipeline.from_pretrained(tmp_path / "final")
    init, _ = build_first_frame_text_encoder("tiny", seed=0)
    assert _equal(pipe.text_encoder, init)


def test_resume_restores_the_text_encoder_and_the_loss_sequence(
    trained_autoencoders, micro_dataset, tmp_path, run_script, check_resume, quick
):
    args = argv(trained_autoencoders, micro_dataset, tmp_path, quick)
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--validation_steps", 10, "--prompt_dropout", 0.5]
    run_script(train_first_frame_ldm, args)
    finished = SketchToFirstFramePipeline.from_pretrained(tmp_path / "final").text_encoder
    assert (tmp_path / "checkpoint-2" / "text_encoder").is_dir()
    assert len(check_resume(train_first_frame_ldm, args, tmp_path)) == 4
    again = SketchToFirstFramePipeline.from_pretrained(tmp_path / "final").text_encoder
    assert all(torch.allclose(v, again.state_dict()[k], atol=1e-6) for k, v in finished.state_dict().items())


def test_ema_averages_the_trained_text_encoder_too_and_resumes_exactly(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    args = argv(trained_autoencoders, micro_dataset, tmp_path / "plain", quick)
    args += ["--max_train_steps", 4, "--checkpoints_total_limit", 3, "--validation_steps", 10]
    run_script(train_first_frame_ldm, args)
    plain = SketchToFirstFramePipeline.from_pretrained(tmp_path / "plain" / "final")
    out = tmp_path / "ema"
    ema_args = [str(out) if a == str(tmp_path / "plain") else a for a in map(str, args)] + ["--use_ema"]
    run_script(train_first_frame_ldm, ema_args)
    averaged = SketchToFirstFramePipeline.from_pretrained(out / "final")
    # The average does not steer training (same losses) but is what final/ holds, for both trained models.
    losses = [r["loss"] for r in read_jsonl(out / "train_log.jsonl")]
    assert losses == pytest.approx([r["loss"] for r in read_jsonl(tmp_path / "plain" / "train_log.jsonl")], rel=1e-6)
    assert not _equal(averaged.text_encoder, plain.text_encoder) and not _equal(averaged.unet, plain.unet)
    # A resume from step 2 restores both averages: the same final weights as the uninterrupted run.
    shutil.rmtree(out / "checkpoint-4")
    shutil.rmtree(out / "final")
    run_script(train_first_frame_ldm, ema_args + ["--resume_from_checkpoint", "latest"])
    again = SketchToFirstFramePipeline.from_pretrained(out / "final")
    for model, other in ((averaged.text_encoder, again.text_encoder), (averaged.unet, again.unet)):
        assert all(torch.allclose(v, other.state_dict()[k], atol=1e-6) for k, v in model.state_dict().items())


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--prompt_dropout", 1.0], "--prompt_dropout: expected 0 <= p < 1"),
    ],
)
def test_bad_prompt_options(extra, message, tmp_path):
    base = ["--vae", "v", "--cond_vae", "c", "--data", "d", "--output_dir", tmp_path]
    with pytest.raises(ValueError, match=message):
        train_first_frame_ldm.parse_args([str(a) for a in base + extra])


def test_init_pipeline_continues_a_trained_stage_and_refuses_other_autoencoders(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    first = tmp_path / "first"
    run_script(train_first_frame_ldm, argv(trained_autoencoders, micro_dataset, first, quick))
    trained = SketchToFirstFramePipeline.from_pretrained(first / "final")
    # A learning rate of ~0: the continued stage is the one it started from (U-Net and text encoder), not a new one.
    more = argv(trained_autoencoders, micro_dataset, tmp_path / "more", quick)
    run_script(
        train_first_frame_ldm, more + ["--init_pipeline", first / "final", "--learning_rate", 1e-12, "--seed", 1]
    )
    continued = SketchToFirstFramePipeline.from_pretrained(tmp_path / "more" / "final")
    for a, b in ((trained.unet, continued.unet), (trained.text_encoder, continued.text_encoder)):
        assert all(torch.allclose(v, b.state_dict()[k], atol=1e-8) for k, v in a.state_dict().items())
    fresh = argv(trained_autoencoders, micro_dataset, tmp_path / "fresh", quick)
    run_script(train_first_frame_ldm, fresh + ["--learning_rate", 1e-12, "--seed", 1])
    assert not _equal(SketchToFirstFramePipeline.from_pretrained(tmp_path / "fresh" / "final").unet, trained.unet)
    other = argv(trained_autoencoders, micro_dataset, tmp_path / "other", quick)
    other[other.index("--cond_vae") + 1] = trained_autoencoders["sketch"]  # same architecture, other weights
    with pytest.raises(ValueError, match="--init_pipeline: expected the stage trained on --cond_vae .*latent space"):
        run_script(train_first_frame_ldm, other + ["--init_pipeline", first / "final"])
    with pytest.raises(ValueError, match="--init_pipeline: expected a SketchToFirstFramePipeline folder"):
        run_script(train_first_frame_ldm, other + ["--init_pipeline", tmp_path])


def test_smoke_weighted_loss_cached_or_not_gives_the_same_weights_and_changes_training(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    from diffusers import AutoencoderKL
    from torch.utils.data import TensorDataset

    from smoke_video.train.objectives import latent_weights, smoke_pixel_weights

    vae = AutoencoderKL.from_pretrained(trained_autoencoders["frame"])
    cond_vae = AutoencoderKL.from_pretrained(trained_autoencoders["masked_sketch"])
    target = torch.full((2, 3, 32, 32), -1.0)
    target[:, :, 8:16, 8:16] = 0.5  # smoke over a black background
    cond, ids = torch.rand(2, 1, 32, 32), torch.zeros(2, 7, dtype=torch.long)
    fn = train_first_frame_ldm.loss_weight_fn(train_first_frame_ldm.parse_args(
        [str(a) for a in ["--vae", "v", "--cond_vae", "c", "--data", "d", "--output_dir", tmp_path,
                           "--smoke_weight", 20, "--smoke_weight_full_at", 0.1]]
    ))  # fmt: skip
    cache = sketch_ldm_data.cache_latents(TensorDataset(cond, target, ids), vae, cond_vae, torch.device("cpu"), fn)
    mean, _, _, weights, cached_ids = cache.tensors
    expected = latent_weights(smoke_pixel_weights(target, 20, 0.1), mean.shape[-2:])
    assert torch.equal(weights, expected) and torch.equal(cached_ids, ids)
    assert float(weights.max()) == pytest.approx(21.0) and float(weights.min()) == pytest.approx(1.0)
    *_, batch_weights, extra = sketch_ldm_data.training_latents((cond, target, ids), vae, cond_vae, False, fn)
    assert torch.equal(batch_weights, expected) and torch.equal(extra[0], ids)
    *_, cached_weights, extra = sketch_ldm_data.training_latents(cache.tensors, vae, cond_vae, True, fn)
    assert torch.equal(cached_weights, expected) and torch.equal(extra[0], ids)

    def losses(name, extra):
        run_script(train_first_frame_ldm, argv(trained_autoencoders, micro_dataset, tmp_path / name, quick) + extra)
        return [r["loss"] for r in read_jsonl(tmp_path / name / "train_log.jsonl")]

    assert losses("weighted", ["--smoke_weight", 20]) != pytest.approx(losses("plain", []), rel=1e-3)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--smoke_weight", -1], "--smoke_weight: expected >= 0"),
        (["--smoke_weight_full_at", 0.1], "--smoke_weight_full_at: expected a distance > 0 with --smoke_weight > 0"),
    ],
)
def test_bad_smoke_weight_options(extra, message, tmp_path):
    base = ["--vae", "v", "--cond_vae", "c", "--data", "d", "--output_dir", tmp_path]
    with pytest.raises(ValueError, match=message):
        train_first_frame_ldm.parse_args([str(a) for a in base + extra])
