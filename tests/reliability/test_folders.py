"""Tampered pipeline folders: each damage is one ValueError at from_pretrained naming folder, component
and field (or keys), before any work; never diffusers' "newly initialized" warning and a run."""

import json
import shutil
from pathlib import Path

import pytest
from safetensors.torch import load_file, save_file

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline


def _weights(folder: Path, component: str) -> Path:
    return next((folder / component).glob("*.safetensors"))


def drop_weight(component: str, index: int = 0):
    def damage(folder: Path) -> None:
        path = _weights(folder, component)
        tensors = load_file(path)
        del tensors[sorted(tensors)[index]]
        save_file(tensors, path)

    return damage


def extra_weight(component: str):
    def damage(folder: Path) -> None:
        import torch

        path = _weights(folder, component)
        tensors = load_file(path)
        tensors["bogus.weight"] = torch.zeros(2)
        save_file(tensors, path)

    return damage


def edit_json(relative: str, **changes):
    def damage(folder: Path) -> None:
        path = folder / relative
        config = json.loads(path.read_text())
        config.update(changes)
        path.write_text(json.dumps(config))  # NaN/Infinity are written as JSON's extension, as Python reads it

    return damage


def remove(relative: str):
    def damage(folder: Path) -> None:
        (folder / relative).unlink()

    return damage


def bad_config(case_id: str, relative: str, **change):
    """A case that sets one field of a JSON file: the message names its component (or the file) and the field."""
    (field,) = change
    return case_id, edit_json(relative, **change), [relative.split("/")[0], field]


# (id, damage, texts the message must contain besides the folder's name)
CASES = [
    ("unet-weight-missing", drop_weight("unet"), ["unet", "missing"]),
    ("psi-unet-weight-missing", drop_weight("psi_unet", 3), ["psi_unet", "missing"]),
    ("frame-vae-weight-missing", drop_weight("frame_vae", -1), ["frame_vae", "missing"]),
    ("text-encoder-weight-missing", drop_weight("text_encoder"), ["text_encoder", "missing"]),
    ("frame-text-encoder-weight-missing", drop_weight("frame_text_encoder", 2), ["frame_text_encoder", "missing"]),
    ("adapter-weight-missing", drop_weight("motion_control_adapter"), ["motion_control_adapter", "missing"]),
    ("psi-vae-weight-unexpected", extra_weight("psi_vae"), ["psi_vae", "unexpected", "bogus.weight"]),
    ("tokenizer-json-deleted", remove("tokenizer/tokenizer.json"), ["tokenizer", "tokenizer.json"]),
    ("frame-tokenizer-json-deleted", remove("frame_tokenizer/tokenizer.json"), ["frame_tokenizer", "tokenizer"]),
    bad_config("scheduler-beta-end-5", "scheduler/scheduler_config.json", beta_end=5),
    bad_config("psi-scheduler-beta-start-negative", "psi_scheduler/scheduler_config.json", beta_start=-0.1),
    bad_config("frame-scheduler-unknown-schedule", "frame_scheduler/scheduler_config.json", beta_schedule="bogus"),
    bad_config("scheduler-timesteps-0", "scheduler/scheduler_config.json", num_train_timesteps=0),
    bad_config("unet-sample-size-600", "unet/config.json", sample_size=600),
    bad_config("psi-unet-sample-size-1e9", "psi_unet/config.json", sample_size=1e9),
    bad_config("frame-unet-norm-eps-0", "frame_unet/config.json", norm_eps=0),
    bad_config("vae-layers-negative", "vae/config.json", layers_per_block=-1),
    bad_config("frame-vae-scaling-nan", "frame_vae/config.json", scaling_factor=float("nan")),
    bad_config("text-encoder-hidden-size-string", "text_encoder/config.json", hidden_size="32"),
    bad_config("adapter-channels-zero", "motion_control_adapter/config.json", in_channels=0),
    bad_config("index-first-frame-steps-1e6", "model_index.json", first_frame_num_inference_steps=1000000),
    bad_config("index-first-frame-steps-0", "model_index.json", first_frame_num_inference_steps=0),
    bad_config("index-psi-guidance-inf", "model_index.json", psi_guidance_scale=float("inf")),
    bad_config("index-first-frame-guidance-string", "model_index.json", first_frame_guidance_scale="high"),
]


@pytest.mark.parametrize("damage, needles", [pytest.param(d, n, id=i) for i, d, n in CASES])
def test_a_damaged_folder_is_refused_at_load(damage, needles, saved_pipeline, tmp_path, capfd, time_limit):
    folder = tmp_path / "damaged"
    shutil.copytree(saved_pipeline, folder)
    damage(folder)
    with time_limit(60), pytest.raises(ValueError) as info:
        SmokeVideoPipeline.from_pretrained(folder)
    message = str(info.value)
    assert str(folder) in message and "expected" in message, message
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    assert "newly initialized" not in capfd.readouterr().err


def test_the_undamaged_folders_load(saved_pipeline):
    """The checks refuse nothing that save_pretrained wrote (the shipped folder: tests/pipelines)."""
    from smoke_video.pretrained import pipeline_path

    SmokeVideoPipeline.from_pretrained(saved_pipeline)
    SmokeVideoPipeline.from_pretrained(pipeline_path())
