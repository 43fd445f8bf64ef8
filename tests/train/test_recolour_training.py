"""Recolour augmentation (sim/recolour.py) on a built dataset, and the training scripts' --recolour_copies."""

import json

import pytest
import torch

from smoke_video.pipelines.components import build_first_frame_text_encoder
from smoke_video.pipelines.pipeline_sketch_ldm import tokenize_prompts
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.sim.recolour import RecolouredDataset, recolour_prompt, render_opacity
from smoke_video.train import train_autoencoder, train_first_frame_ldm, train_stream_ldm
from smoke_video.train.sketch_ldm_data import SketchPairs


def _uint8(image):
    return ((image + 1) * 127.5).round().to(torch.uint8).permute(1, 2, 0).numpy()


@pytest.mark.parametrize("kind, field", [("masked_sketch_to_frame", "first_frame"), ("video", "video")])
def test_copies_are_the_same_smoke_in_other_looks(micro_dataset, kind, field):
    base = SmokeDataset(micro_dataset, kind, "train")
    data = RecolouredDataset(base, copies=2, seed=3)
    n = len(base)
    assert len(data) == 3 * n
    changed = 0
    for i in range(n):
        original = data[i]
        assert original["prompt"] == base[i]["prompt"] and torch.equal(original[field], base[i][field])
        look = data.look(original["scene"])
        for k in (1, 2):
            copy = data[k * n + i]
            assert torch.equal(copy[field], data[k * n + i][field])  # deterministic: the same item every epoch
            keep = [key for key in original if key not in ("prompt", "first_frame", "video")]
            assert all(
                torch.equal(copy[key], original[key]) if torch.is_tensor(copy[key]) else copy[key] == original[key]
                for key in keep
            )
            frames = copy[field] if copy[field].ndim == 4 else copy[field][None]
            before = original[field] if original[field].ndim == 4 else original[field][None]
            words = (
                copy["prompt"].split(" smoke ")[0].split()[-1],
                copy["prompt"].rsplit(", ", 1)[1][: -len(" background")],
            )
            new_look = type(look)(smoke_colour=words[0], background=words[1], gain=look.gain, thickness=look.thickness)
            assert copy["prompt"] == recolour_prompt(original["prompt"], look, new_look)
            for a, b in zip(frames, before):  # the same opacity, rendered in the look the prompt names
                assert abs(render_opacity(_uint8(a), new_look) - render_opacity(_uint8(b), look)).max() < 0.03
            changed += copy["prompt"] != original["prompt"]
            if field == "video":
                assert torch.equal(copy["first_frame"], copy["video"][0])
    assert changed >= n  # most copies show another look
    with pytest.raises(IndexError):
        data[3 * n]
    with pytest.raises(ValueError, match="expected copies an int >= 0"):
        RecolouredDataset(base, copies=-1)


def test_the_first_frame_pairs_carry_the_rewritten_prompt(trained_autoencoders, micro_dataset):
    from diffusers import AutoencoderKL

    _, tokenizer = build_first_frame_text_encoder("tiny", 0)
    vae = AutoencoderKL.from_pretrained(trained_autoencoders["frame"])
    plain = SketchPairs(micro_dataset, "first_frame", "train", vae, tokenizer)
    pairs = SketchPairs(micro_dataset, "first_frame", "train", vae, tokenizer, recolour_copies=1)
    n = len(plain)
    assert len(pairs) == 2 * n
    recoloured = RecolouredDataset(SmokeDataset(micro_dataset, "masked_sketch_to_frame", "train"), 1)
    for i in range(n):
        cond, target, ids = pairs[n + i]
        assert torch.equal(cond, plain[i][0])  # the masked sketch stays
        assert torch.equal(target, recoloured[n + i]["first_frame"])
        assert torch.equal(ids, tokenize_prompts(tokenizer, [recoloured[n + i]["prompt"]])[0])


def test_train_autoencoder_trains_on_the_copies_and_refuses_them_for_other_targets(
    micro_dataset, tmp_path, run_script, quick
):
    base = ["--data", micro_dataset, "--output_dir", tmp_path, *quick, "--num_validation_samples", 4]
    base += ["--latent_stat_samples", 16, "--target", "frame"]
    frames = len(SmokeDataset(micro_dataset, "video", "train", sample_frames=1, sample_stride=1, window_step=1))
    with pytest.raises(ValueError, match=f"--train_batch_size: expected at most the {frames} training samples"):
        run_script(train_autoencoder, [*base, "--train_batch_size", frames + 1])
    run_script(train_autoencoder, [*base, "--train_batch_size", frames + 1, "--recolour_copies", 1])  # 2x the frames
    assert json.loads((tmp_path / "final" / "training.json").read_text())["args"]["recolour_copies"] == 1
    with pytest.raises(ValueError, match="--recolour_copies: expected --target frame or video_frame"):
        run_script(train_autoencoder, [*base[:-1], "psi", "--recolour_copies", 1])
    with pytest.raises(ValueError, match="--recolour_copies: expected >= 0"):
        run_script(train_autoencoder, [*base, "--recolour_copies", -2])


def test_train_first_frame_ldm_caches_the_copies_and_the_stream_takes_none(
    trained_autoencoders, micro_dataset, tmp_path, run_script, quick
):
    pairs = len(SmokeDataset(micro_dataset, "masked_sketch_to_frame", "train"))
    args = ["--vae", trained_autoencoders["frame"]]
    args += ["--cond_vae", trained_autoencoders["masked_sketch"], "--data", micro_dataset, "--output_dir", tmp_path]
    args += [*quick, "--num_validation_samples", 2, "--validation_inference_steps", 2, "--num_validation_images", 1]
    with pytest.raises(ValueError, match=f"--train_batch_size: expected at most the {pairs} training samples"):
        run_script(train_first_frame_ldm, [*args, "--train_batch_size", pairs + 1])
    run_script(
        train_first_frame_ldm, [*args, "--train_batch_size", pairs + 1, "--recolour_copies", 2]
    )  # cached latents
    assert json.loads((tmp_path / "final" / "training.json").read_text())["args"]["recolour_copies"] == 2
    stream = ["--vae", trained_autoencoders["psi"], "--cond_vae", trained_autoencoders["sketch"]]
    with pytest.raises(SystemExit):  # a flag of the first-frame stage only
        run_script(train_stream_ldm, [*stream, *args[4:], "--recolour_copies", 1])
