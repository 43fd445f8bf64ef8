"""pipelines/style_decoding.py: a styled video decodes with the style base's autoencoder on the video's latent space."""

import copy
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.pipelines.style_decoding import decoding_with_style, latent_space_differences


@pytest.fixture(scope="module")
def pipe():
    pipe = SmokeVideoPipeline.from_preset("tiny")
    pipe.set_progress_bar_config(disable=True)
    return pipe


def retuned_decoder(vae):
    """A copy of `vae` with its decoder changed: the same latent space, another decoder (a style decoder)."""
    other = copy.deepcopy(vae)
    with torch.no_grad():
        other.decoder.conv_out.weight.mul_(-1.0)
    return other


def test_latent_space_differences_names_what_differs(pipe):
    vae = pipe.video_pipeline.vae
    assert latent_space_differences(vae, copy.deepcopy(vae)) == []
    assert latent_space_differences(vae, retuned_decoder(vae)) == []
    moved = copy.deepcopy(vae)
    with torch.no_grad():
        moved.encoder.conv_in.weight.add_(0.1)
    assert latent_space_differences(vae, moved) == ["encoder.conv_in.weight"]
    rescaled = copy.deepcopy(vae)
    rescaled.register_to_config(scaling_factor=2.0 * vae.config.scaling_factor)
    assert latent_space_differences(vae, rescaled) == ["config.scaling_factor"]


def test_the_style_vae_is_swapped_in_for_the_call_and_restored(pipe):
    video = SimpleNamespace(vae=pipe.video_pipeline.vae)
    tuned = retuned_decoder(video.vae)
    with decoding_with_style(video, SimpleNamespace(pipeline=SimpleNamespace(vae=tuned))) as swapped:
        assert swapped and video.vae is tuned
    assert video.vae is pipe.video_pipeline.vae
    with pytest.raises(RuntimeError, match="boom"):
        with decoding_with_style(video, SimpleNamespace(pipeline=SimpleNamespace(vae=tuned))):
            raise RuntimeError("boom")
    assert video.vae is pipe.video_pipeline.vae
    moved = copy.deepcopy(video.vae)
    with torch.no_grad():
        moved.encoder.conv_in.weight.add_(0.1)
    for style in (None, SimpleNamespace(pipeline=SimpleNamespace(vae=moved)), SimpleNamespace(pipeline=None)):
        with decoding_with_style(video, style) as swapped:
            assert not swapped and video.vae is pipe.video_pipeline.vae


def test_a_styled_video_decodes_with_the_style_base_autoencoder(pipe, tiny_img2img, monkeypatch):
    base = tiny_img2img()
    tuned = retuned_decoder(pipe.video_pipeline.vae)
    base.register_modules(vae=tuned)  # the style base on the video's latent space, with its own decoder
    step = LoRAStyleStep(base, prompt="sks smoke", strength=0.5, num_inference_steps=2, guidance_scale=1.0)
    seen = []
    call = MotionControlVideoPipeline.__call__

    def spy(self, *args, **kwargs):
        seen.append(self.vae)
        return call(self, *args, **kwargs)

    monkeypatch.setattr(MotionControlVideoPipeline, "__call__", spy)
    sketch = np.zeros((16, 16), np.float32)
    sketch[4:12, 8] = 1.0
    kwargs = {"num_frames": 2, "num_inference_steps": 1, "output_type": "np"}
    pipe(sketch, "white smoke", style=step, generator=torch.Generator().manual_seed(0), **kwargs)
    pipe(sketch, "white smoke", generator=torch.Generator().manual_seed(0), **kwargs)
    assert seen[0] is tuned and seen[1] is not tuned
    assert pipe.video_pipeline.vae is seen[1]
