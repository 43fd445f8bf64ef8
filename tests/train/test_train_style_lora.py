"""train_style_lora.py: 2 steps, the base stays bit-identical, exact resume, final/ loads with LoRAStyleStep."""

import json

import numpy as np
import PIL.Image
import pytest
import torch
from diffusers import StableDiffusionImg2ImgPipeline

from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.train import train_style_lora
from smoke_video.train.validation import TRAIN_LOG, read_jsonl


@pytest.fixture(scope="module")
def img2img_folder(tmp_path_factory, tiny_img2img):
    """The tiny random SD-layout img2img pipeline of `tiny_img2img`, saved."""
    path = tmp_path_factory.mktemp("img2img")
    tiny_img2img().save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def style_dir(tmp_path_factory):
    """Three 'stylised smoke' images (striped colour fields); one has its own caption file."""
    path = tmp_path_factory.mktemp("style")
    rng = np.random.default_rng(0)
    for i in range(3):
        image = (rng.random((24, 20, 3)) * 80).astype(np.uint8)
        image[:, ::4] = (200, 40 * i, 255 - 60 * i)
        PIL.Image.fromarray(image).save(path / f"style_{i}.png")
    (path / "style_1.txt").write_text("{trigger} ink painting of smoke")
    (path / "notes.md").write_text("not an image")
    return path


def args_for(img2img_folder, style_dir, out, quick):
    return [
        *["--pipeline", img2img_folder, "--images", style_dir, "--trigger", "sks", "--output_dir", out, *quick],
        *["--train_batch_size", 2, "--validation_inference_steps", 2, "--learning_rate", 1e-2],
    ]


def test_two_steps_base_frozen_and_the_lora_loads_with_the_style_step(
    img2img_folder, style_dir, tmp_path, run_script, quick
):
    run_script(train_style_lora, args_for(img2img_folder, style_dir, tmp_path, quick) + ["--use_ema", "--random_flip"])
    final = tmp_path / "final"
    assert (final / "pytorch_lora_weights.safetensors").is_file()
    training = json.loads((final / "training.json").read_text())
    assert training["steps"] == 2 and training["resolution"] == 16
    assert training["captions"] == ["sks style smoke", "sks ink painting of smoke", "sks style smoke"]
    record = read_jsonl(tmp_path / "validation.jsonl")[-1]
    assert record["lora_effect"] > 0 and "val_loss_t500" in record
    assert [r["step"] for r in read_jsonl(tmp_path / "train_log.jsonl")] == [1, 2]

    base = StableDiffusionImg2ImgPipeline.from_pretrained(img2img_folder, safety_checker=None)
    base.set_progress_bar_config(disable=True)
    frame = torch.rand(1, 3, 16, 16, generator=torch.Generator().manual_seed(3))

    def run(step):
        return step(frame, "sks smoke", generator=torch.Generator().manual_seed(0))

    plain = run(LoRAStyleStep(base, strength=0.6, num_inference_steps=2))
    styled_step = LoRAStyleStep.from_lora(base, final, strength=0.6, num_inference_steps=2)
    styled = run(styled_step)
    assert (styled - plain).abs().max() > 1e-4  # the trained LoRA changes the output
    styled_step.lora_scale = 0.0
    assert torch.allclose(run(styled_step), plain, atol=1e-5)
    # Only LoRA tensors were saved: the base U-Net, text encoder and VAE were not trained.
    from safetensors.torch import load_file

    keys = load_file(final / "pytorch_lora_weights.safetensors")
    assert keys and all("lora" in k for k in keys)


def test_base_weights_stay_bit_identical(img2img_folder, style_dir, tmp_path, run_script, quick, monkeypatch):
    """The U-Net's base weights, text encoder and VAE of the pipeline trained on are unchanged after training."""
    captured = {}
    original = StableDiffusionImg2ImgPipeline.from_pretrained.__func__

    def spy(cls, *args, **kwargs):
        pipe = original(cls, *args, **kwargs)
        captured["pipe"] = pipe
        captured["before"] = {
            name: {k: v.clone() for k, v in getattr(pipe, name).state_dict().items()}
            for name in ("unet", "text_encoder", "vae")
        }
        return pipe

    monkeypatch.setattr(StableDiffusionImg2ImgPipeline, "from_pretrained", classmethod(spy))
    run_script(train_style_lora, args_for(img2img_folder, style_dir, tmp_path, quick))
    pipe, before = captured["pipe"], captured["before"]
    for name in ("text_encoder", "vae"):
        after = getattr(pipe, name).state_dict()
        assert all(torch.equal(after[k], v) for k, v in before[name].items()), name
    after = pipe.unet.state_dict()
    base_keys = [k for k in after if "lora" not in k]
    assert len(base_keys) > 0 and any("lora" in k for k in after)
    for k in base_keys:
        original_key = k.replace(".base_layer", "")
        assert torch.equal(after[k], before["unet"][original_key]), k


def test_resume_reproduces_the_uninterrupted_loss_sequence(
    img2img_folder, style_dir, tmp_path, run_script, check_resume, quick
):
    args = args_for(img2img_folder, style_dir, tmp_path, quick) + ["--max_train_steps", 4, "--use_ema"]
    args += ["--train_batch_size", 1, "--checkpoints_total_limit", 3, "--validation_steps", 3]
    run_script(train_style_lora, args)
    lora = (tmp_path / "final" / "pytorch_lora_weights.safetensors").read_bytes()
    assert len(check_resume(train_style_lora, args, tmp_path)) == 4
    from safetensors.torch import load

    again = load((tmp_path / "final" / "pytorch_lora_weights.safetensors").read_bytes())
    for k, v in load(lora).items():  # the EMA of the LoRA resumed too
        assert torch.allclose(again[k], v, atol=1e-6), k


def test_images_folder_must_hold_images(img2img_folder, tmp_path, run_script, quick):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="--images: expected a folder with"):
        run_script(train_style_lora, args_for(img2img_folder, tmp_path / "empty", tmp_path / "out", quick))


def test_a_procedural_paired_style_on_the_image_unet_loads_into_the_shipped_layout(
    image_unet_final, micro_dataset, tmp_path, run_script, quick
):
    """--procedural_style makes its own images (and sources); the assembled style_base/ + styles/NAME/ load."""
    from smoke_video.pipelines.style_library import check_lora_fits, load_style_base, read_style_record
    from smoke_video.train.assemble_styles import add_styles, style_card

    out = tmp_path / "style"
    argv = ["--pipeline", image_unet_final, "--procedural_style", "inkwash", "--paired", "--data", micro_dataset]
    argv += ["--output_dir", out, *quick, "--num_style_images", 4, "--num_validation_frames", 1, "--rank", 2]
    argv += [
        "--lora_targets",
        "to_q",
        "to_v",
        "conv1",
        "--validation_inference_steps",
        2,
        "--validation_strength",
        0.5,
    ]
    run_script(train_style_lora, argv)
    assert len(list((out / "style_images").glob("*.png"))) == 4
    assert len(list((out / "style_images" / "sources").glob("*.png"))) == 4
    record = read_style_record(out / "final")
    assert (record["trigger"], record["strength"], record["paired"]) == ("inkwash", 0.5, True)
    assert record["prompt"].startswith("inkwash style, ink wash painting of smoke")
    metrics = json.loads((out / "final" / "training.json").read_text())["final_metrics"]
    assert {"style_psnr", "style_psnr_lora_off", "style_psnr_unstyled"} <= set(metrics)

    model = tmp_path / "model"
    model.mkdir()
    add_styles(model, image_unet_final, {"inkwash": out / "final"}, tmp_path)
    base = load_style_base(model)
    check_lora_fits(base, model / "styles" / "inkwash")  # conv LoRA tensors included
    base.load_lora_weights(model / "styles" / "inkwash", weight_name="pytorch_lora_weights.safetensors")
    assert any("| inkwash | `inkwash` |" in line for line in style_card(model))
    from smoke_video.provenance import absolute_paths_in

    assert absolute_paths_in(model) == []


def test_a_one_step_paired_style_trains_the_step_it_runs_and_records_its_spacing(
    image_unet_final, micro_dataset, tmp_path, run_script, quick, monkeypatch
):
    """--paired_one_step: every training x_t is the source noised to the one img2img timestep (mix 1)."""
    from smoke_video.pipelines.style_library import read_style_record
    from smoke_video.train import paired_style_objective

    seen = []
    paired = paired_style_objective.paired_noisy_latents

    def spy(styled, source, noise, timesteps, scheduler, max_timestep, mix):
        seen.append((timesteps.tolist(), max_timestep, mix.tolist()))
        return paired(styled, source, noise, timesteps, scheduler, max_timestep, mix)

    monkeypatch.setattr(train_style_lora, "paired_noisy_latents", spy)
    out = tmp_path / "one"
    argv = ["--pipeline", image_unet_final, "--procedural_style", "inkwash", "--paired", "--data", micro_dataset]
    argv += ["--output_dir", out, *quick, "--num_style_images", 2, "--num_validation_frames", 1, "--rank", 2]
    argv += ["--train_batch_size", 2, "--lora_targets", "to_q", "conv1", "--paired_one_step"]
    one_step = ["--validation_inference_steps", 10, "--validation_strength", 0.1]
    run_script(train_style_lora, argv + one_step + ["--smoke_matte", 0.02, 0.1])
    assert seen and all(t == [99, 99] and m == 99 and mix == [1.0, 1.0] for t, m, mix in seen)
    record = read_style_record(out / "final")
    assert record["timestep_spacing"] == "trailing" and record["paired_one_step"] is True
    assert record["smoke_matte"] == [0.02, 0.1]
    with pytest.raises(ValueError, match=r"--smoke_matte: expected None or two numbers 0 <= low < high <= 1"):
        run_script(train_style_lora, argv + one_step + ["--smoke_matte", 0.2, 0.1])
    assert (record["strength"], record["num_inference_steps"]) == (0.1, 10)
    with pytest.raises(ValueError, match=r"--paired_one_step: expected --validation_inference_steps x "):
        run_script(train_style_lora, argv + ["--validation_inference_steps", 10, "--validation_strength", 0.25])
    with pytest.raises(ValueError, match="--paired_one_step: expected --paired and no --paired_max_timestep"):
        run_script(train_style_lora, argv + ["--paired_max_timestep", 50])


def _autoencoder_with(folder, out, prefix):
    """The base's autoencoder with the weights under `prefix` moved a little, saved to `out`."""
    from diffusers import AutoencoderKL

    vae = AutoencoderKL.from_pretrained(folder / "vae")
    with torch.no_grad():
        for name, tensor in vae.state_dict().items():
            if name.startswith(prefix) and tensor.is_floating_point():
                tensor.add_(0.05)
    vae.save_pretrained(out)
    return out


def test_the_pixel_loss_trains_through_the_style_decoder_and_a_decoder_of_another_latent_space_is_refused(
    image_unet_final, micro_dataset, tmp_path, run_script, quick
):
    """--pixel_decoder decodes validation (and, weighted, the loss) with the style base's decoder; its first step's
    loss is the denoising loss plus the weighted pixel MSE, so it is larger than the same step without it."""
    decoder = _autoencoder_with(image_unet_final, tmp_path / "style_decoder", "decoder.")
    argv = ["--pipeline", image_unet_final, "--procedural_style", "inkwash", "--paired", "--data", micro_dataset]
    argv += [*quick, "--num_style_images", 2, "--num_validation_frames", 1, "--rank", 2, "--train_batch_size", 2]
    argv += ["--lora_targets", "to_q", "conv1", "--paired_one_step", "--validation_inference_steps", 10]
    argv += ["--validation_strength", 0.1, "--pixel_decoder", decoder]
    first = {}
    for weight in (0.0, 10.0):
        out = tmp_path / f"w{weight}"
        run_script(train_style_lora, argv + ["--output_dir", out, "--pixel_loss_weight", weight])
        first[weight] = read_jsonl(out / TRAIN_LOG)[0]["loss"]
        metrics = json.loads((out / "final" / "training.json").read_text())["final_metrics"]
        assert 0.0 <= metrics["style_mask_iou"] <= 1.0
    assert first[10.0] > first[0.0] + 1e-3
    other = _autoencoder_with(image_unet_final, tmp_path / "other", "encoder.")
    with pytest.raises(ValueError, match=r"--pixel_decoder .*: expected an autoencoder on the base's latent space"):
        run_script(train_style_lora, argv[:-1] + [other, "--output_dir", tmp_path / "bad", "--pixel_loss_weight", 1])
    with pytest.raises(ValueError, match=r"--pixel_loss_weight: expected a finite number >= 0, got -1.0"):
        train_style_lora.parse_args(
            [str(a) for a in argv + ["--output_dir", tmp_path / "x", "--pixel_loss_weight", -1]]
        )
