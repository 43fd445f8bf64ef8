"""The style base's own decoder: train_autoencoder.py --train_decoder_only --style_copies, assembled as style_base/vae."""

import pytest
import torch
from diffusers import AutoencoderKL

from smoke_video.pipelines.style_library import load_style_base
from smoke_video.train import train_autoencoder
from smoke_video.train.assemble_styles import STYLE_DECODER, add_styles, decoder_lines, style_entries


@pytest.fixture(scope="module")
def style_decoder(image_unet_final, micro_dataset, tmp_path_factory):
    """final/ of the base's autoencoder with its decoder fine-tuned 2 steps on plain and pencil-styled frames."""
    out = tmp_path_factory.mktemp("style_decoder")
    argv = ["--target", "frame", "--data", micro_dataset, "--output_dir", out, "--init_from", image_unet_final / "vae"]
    argv += [
        "--train_decoder_only",
        "--style_copies",
        "pencil",
        "--learning_rate",
        1e-2,
        "--num_validation_samples",
        4,
    ]
    argv += ["--max_train_steps", 2, "--train_batch_size", 4, "--checkpointing_steps", 2, "--validation_steps", 2]
    argv += ["--latent_stat_samples", 16, "--latent_shift", "off"]
    train_autoencoder.main(train_autoencoder.parse_args([str(a) for a in argv]))
    return out / "final"


def test_the_style_base_gets_the_style_decoder_and_keeps_the_latent_space(image_unet_final, style_decoder, tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    add_styles(model, image_unet_final, {}, tmp_path, decoder=style_decoder)
    vae = load_style_base(model).vae
    base = AutoencoderKL.from_pretrained(image_unet_final / "vae")
    decoder = AutoencoderKL.from_pretrained(style_decoder)
    ours, before, tuned = vae.state_dict(), base.state_dict(), decoder.state_dict()
    assert all(torch.equal(ours[k], before[k]) for k in ours if k.startswith(("encoder.", "quant_conv.")))
    assert all(torch.equal(ours[k], tuned[k]) for k in ours)
    assert any(not torch.equal(before[k], tuned[k]) for k in before if k.startswith("decoder."))
    assert (model / "style_base" / "vae" / "training.json").is_file()
    assert "through pencil" in " ".join(decoder_lines(model))


def test_a_decoder_from_another_latent_space_is_refused(image_unet_final, style_decoder, tmp_path):
    other = AutoencoderKL.from_pretrained(style_decoder)
    with torch.no_grad():
        other.encoder.conv_in.weight.add_(0.1)
    other.save_pretrained(tmp_path / "other")
    model = tmp_path / "model"
    model.mkdir()
    with pytest.raises(ValueError, match="keep the base's latent space"):
        add_styles(model, image_unet_final, {}, tmp_path, decoder=tmp_path / "other")
    with pytest.raises(ValueError, match="expected a 'style_base' entry"):
        add_styles(model, None, {}, tmp_path, decoder=style_decoder)


def test_the_decoder_entry_is_not_read_as_a_style():
    base, styles = style_entries({"style_base": "{a}", STYLE_DECODER: "{b}", "style_pencil": "{c}", "video": "{d}"})
    assert base == "{a}" and styles == {"pencil": "{c}"}
