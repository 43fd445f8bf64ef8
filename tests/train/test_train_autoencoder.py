"""train_autoencoder.py: 2 steps per target, the measured latent scale, ψ scale, exact resume, final/ loads."""

import json
import shutil

import pytest
import torch
from diffusers import AutoencoderKL

from smoke_video.models.stream_autoencoder import StreamFunctionAutoencoderKL
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.train import train_autoencoder
from smoke_video.train.train_autoencoder import AutoencoderInputs
from smoke_video.train.validation import read_jsonl


def test_every_target_trains_and_stores_its_measured_latent_scale(trained_autoencoders, micro_dataset):
    psi_max = SmokeDataset(micro_dataset, "sketch_to_psi", "train").psi_abs_max
    for target, final in trained_autoencoders.items():
        cls = StreamFunctionAutoencoderKL if target == "psi" else AutoencoderKL
        vae = cls.from_pretrained(final)
        assert type(vae) is cls
        training = json.loads((final / "training.json").read_text())
        assert training["steps"] == 2 and training["target"] == target
        assert vae.config.scaling_factor == pytest.approx(1.0 / training["latent_std"])
        assert vae.config.scaling_factor != pytest.approx(0.18215)
        # The stored scale really whitens the latents: encode the train data again and check.
        x = torch.stack([AutoencoderInputs(micro_dataset, target, "train", psi_max)[i] for i in range(16)])
        with torch.no_grad():
            z = vae.encode(x).latent_dist.mode()
        shift = vae.config.shift_factor or 0.0
        scaled = (z - shift) * vae.config.scaling_factor
        assert float(scaled.std()) == pytest.approx(1.0, rel=1e-3)
        if target in ("frame", "video_frame"):
            assert vae.config.shift_factor is None  # SD-layout pipelines ignore shift_factor
        else:
            assert abs(float(scaled.mean())) < 1e-3
        out = final.parent
        logs = read_jsonl(out / "train_log.jsonl")
        assert [r["step"] for r in logs] == [1, 2] and all(r["loss"] > 0 and "lr" in r and "wall" in r for r in logs)
        metrics = read_jsonl(out / "validation.jsonl")[-1]
        expected = {"psi": "psi_pearson", "frame": "psnr", "video_frame": "psnr"}.get(target, "mse_all_background")
        assert expected in metrics and "mse" in metrics
        assert (out / metrics["images"] / "sample_0.png").is_file()
        assert json.loads((out / "train_config.json").read_text())["target"] == target
    psi = StreamFunctionAutoencoderKL.from_pretrained(trained_autoencoders["psi"])
    assert psi.config.psi_scale == pytest.approx(psi_max)


def test_resume_reproduces_the_uninterrupted_loss_sequence(micro_dataset, tmp_path, run_script, quick):
    """4 steps with checkpoints at 2 and 4; then rerun from checkpoint-2: steps 3-4 get the same losses."""
    argv = ["--target", "sketch", "--data", micro_dataset, "--output_dir", tmp_path, *quick, "--max_train_steps", 4]
    argv += [
        "--gradient_accumulation_steps",
        2,
        "--use_ema",
        "--num_validation_samples",
        2,
        "--latent_stat_samples",
        8,
    ]
    argv += ["--checkpoints_total_limit", 3]
    run_script(train_autoencoder, argv)
    full = read_jsonl(tmp_path / "train_log.jsonl")
    weights = AutoencoderKL.from_pretrained(tmp_path / "final").state_dict()
    shutil.rmtree(tmp_path / "checkpoint-4")
    shutil.rmtree(tmp_path / "final")
    run_script(train_autoencoder, argv + ["--resume_from_checkpoint", "latest"])
    resumed = read_jsonl(tmp_path / "train_log.jsonl")
    assert [r["step"] for r in resumed] == [1, 2, 3, 4]
    assert resumed[:2] == full[:2]  # kept from before the resume
    for a, b in zip(full[2:], resumed[2:]):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-5) and b["lr"] == pytest.approx(a["lr"])
    again = AutoencoderKL.from_pretrained(tmp_path / "final").state_dict()
    for key, value in weights.items():  # EMA weights included
        assert torch.allclose(again[key], value, atol=1e-6), key


def test_bad_arguments_say_what_was_expected(micro_dataset, tmp_path, run_script):
    with pytest.raises(SystemExit):
        train_autoencoder.parse_args(["--data", str(micro_dataset), "--output_dir", str(tmp_path)])  # no --target
    with pytest.raises(ValueError, match="--train_batch_size: expected at most the 16 training samples"):
        argv = [
            "--target",
            "masked_sketch",
            "--data",
            micro_dataset,
            "--output_dir",
            tmp_path,
            "--train_batch_size",
            500,
        ]
        run_script(train_autoencoder, argv)


def test_smoke_pixel_weights_count_the_smoke_not_the_background():
    from smoke_video.train.objectives import smoke_pixel_weights

    frames = torch.full((1, 3, 16, 16), -1.0)  # black background
    frames[:, :, 6:9, 6:9] = 1.0  # a white puff: RGB distance 2 in [-1, 1] units = 1 in [0, 1] units
    weights = smoke_pixel_weights(frames, 20.0)
    assert weights.shape == (1, 1, 16, 16)
    assert float(weights[0, 0, 0, 0]) == pytest.approx(1.0)  # background: plain MSE
    assert float(weights[0, 0, 7, 7]) == pytest.approx(1.0 + 20.0 * 3**0.5)  # smoke: 1 + W x distance
    assert torch.equal(smoke_pixel_weights(frames, 0.0), torch.ones_like(weights))
    frames[:, :, 2:4, 2:4] = -0.8  # a thin grey wisp: distance 0.1 x sqrt(3)
    linear, saturated = smoke_pixel_weights(frames, 20.0), smoke_pixel_weights(frames, 20.0, full_at=0.1)
    assert float(linear[0, 0, 2, 2]) == pytest.approx(1.0 + 20.0 * 0.1 * 3**0.5)
    assert float(saturated[0, 0, 2, 2]) == pytest.approx(21.0) == float(saturated[0, 0, 7, 7])  # thin = thick
    assert float(saturated[0, 0, 0, 0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--smoke_weight_full_at", "0.1"], "--smoke_weight_full_at: expected a distance > 0 with --smoke_weight > 0"),
        (["--smoke_weight", "5", "--smoke_weight_full_at", "0"], "--smoke_weight_full_at: expected a distance > 0"),
    ],
)
def test_bad_smoke_weight_options(extra, message):
    base = ["--target", "frame", "--data", "d", "--output_dir", "o"]
    with pytest.raises(ValueError, match=message):
        train_autoencoder.parse_args(base + extra)


def test_decoder_only_fine_tuning_keeps_the_latent_space(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    """--init_from + --train_decoder_only: encoder, quant conv and latent scale bit-identical; the decoder moves."""
    start = trained_autoencoders["frame"]
    argv = ["--target", "frame", "--data", micro_dataset, "--output_dir", tmp_path, *quick, "--init_from", start]
    argv += ["--train_decoder_only", "--smoke_weight", 20, "--num_validation_samples", 4, "--latent_stat_samples", 16]
    run_script(train_autoencoder, argv)
    before, after = AutoencoderKL.from_pretrained(start), AutoencoderKL.from_pretrained(tmp_path / "final")
    old, new = before.state_dict(), after.state_dict()
    for key in old:
        if key.startswith(("encoder.", "quant_conv.")):
            assert torch.equal(old[key], new[key]), key
    assert any(not torch.equal(old[k], new[k]) for k in old if k.startswith("decoder."))
    assert after.config.scaling_factor == before.config.scaling_factor  # models trained on these latents still fit
    metrics = read_jsonl(tmp_path / "validation.jsonl")[-1]
    assert 0.0 <= metrics["smoke_colour_agreement"] <= 1.0 and 0.0 <= metrics["background_agreement"] <= 1.0
    training = json.loads((tmp_path / "final" / "training.json").read_text())
    assert training["args"]["train_decoder_only"] is True and training["args"]["smoke_weight"] == 20


def test_init_from_and_smoke_weight_are_checked(micro_dataset, tmp_path, run_script):
    base = ["--data", micro_dataset, "--output_dir", tmp_path]
    with pytest.raises(ValueError, match="--train_decoder_only: expected --init_from FOLDER"):
        run_script(train_autoencoder, [*base, "--target", "frame", "--train_decoder_only"])
    with pytest.raises(ValueError, match="--init_from: expected an autoencoder folder with config.json"):
        run_script(train_autoencoder, [*base, "--target", "frame", "--init_from", tmp_path / "none"])
    with pytest.raises(ValueError, match="--smoke_weight: expected --target frame"):
        run_script(train_autoencoder, [*base, "--target", "psi", "--smoke_weight", 5])
    with pytest.raises(ValueError, match="--smoke_weight: expected >= 0"):
        run_script(train_autoencoder, [*base, "--target", "frame", "--smoke_weight", -1])


def test_frame_targets_build_their_own_stages_autoencoder():
    """`frame` is the first-frame LDM's autoencoder, `video_frame` the video's: the cpu preset gives both 4x (the
    video stage works on the first frame's latent space), the sd15 preset 8x / 8x on other sizes."""
    from argparse import Namespace

    from smoke_video.train.train_autoencoder import build_autoencoder

    def built(target: str, preset: str) -> AutoencoderKL:
        return build_autoencoder(Namespace(target=target, init_from=None, model_preset=preset, seed=0), 1.0)

    first, video = built("frame", "cpu"), built("video_frame", "cpu")
    assert len(first.config.block_out_channels) == 3 and len(video.config.block_out_channels) == 3
    tiny_first, tiny_video = built("frame", "tiny"), built("video_frame", "tiny")
    assert tiny_first.config == tiny_video.config  # one folder can serve both stages when the preset says so
    x = torch.zeros(1, 3, 64, 64)
    with torch.no_grad():
        assert first.encode(x).latent_dist.mode().shape == (1, 4, 16, 16)
        assert video.encode(x).latent_dist.mode().shape == (1, 4, 16, 16)
