"""SmokeVideoPipeline end to end on the tiny preset: outputs, determinism, conditions, save/load, configs, errors."""

import json

import numpy as np
import PIL.Image
import pytest
import torch
import yaml
from diffusers import DiffusionPipeline, MotionAdapter, UNet2DConditionModel

from smoke_video.pipelines import presets
from smoke_video.pipelines.components import build_components
from smoke_video.pipelines.pipeline_motion_control_video import (
    DEFAULT_VIDEO_GUIDANCE_SCALE,
    MotionControlVideoPipeline,
)
from smoke_video.pipelines.pipeline_sketch_ldm import SketchToStreamPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.psi_image import psi_to_rgb


SIZE = {"height": 32, "width": 32, "num_frames": 2, "num_inference_steps": 2, "guidance_scale": 1.0}


@pytest.fixture(scope="module")
def pipe() -> SmokeVideoPipeline:
    pipe = SmokeVideoPipeline.from_config("tiny")
    pipe.set_progress_bar_config(disable=True)
    return pipe


def sketch() -> np.ndarray:
    """Black strokes on white, 40x60: exercises polarity and letterboxing on the way in."""
    a = np.full((40, 60), 255, np.uint8)
    a[10:13, 5:55] = 0
    a[5:35, 28:31] = 0
    return a


def erase_right_half() -> np.ndarray:
    m = np.zeros((40, 60), np.uint8)
    m[:, 30:] = 255
    return m


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def reference(pipe):
    return pipe(sketch(), "white smoke", generator=gen(), output_type="pt", **SIZE)


def test_end_to_end_outputs_and_intermediates(reference):
    out = reference
    assert out.frames.shape == (1, 2, 3, 32, 32)  # (B, F, 3, H, W)
    assert 0.0 <= float(out.frames.min()) <= float(out.frames.max()) <= 1.0
    assert out.psi.shape == (1, 1, 32, 32) and out.psi_image.shape == (1, 3, 32, 32)
    assert out.first_frame.shape == (1, 3, 32, 32) and out.styled_first_frame is None
    assert out.masked_sketch.shape == (1, 1, 32, 32) and float(out.masked_sketch.max()) == 1.0
    # The OMCM input is the rainbow colormap of the returned ψ.
    expected = torch.from_numpy(psi_to_rgb(out.psi[0, 0].numpy())).permute(2, 0, 1).float() / 255.0
    assert torch.allclose(out.psi_image[0], expected)


def test_same_generator_same_video_other_seed_differs_and_other_output_types(pipe, reference):
    np_out = pipe(sketch(), "white smoke", generator=gen(), output_type="np", **SIZE)
    assert np_out.frames.shape == (1, 2, 32, 32, 3) and np_out.psi.shape == (1, 32, 32)
    assert np.array_equal(np_out.frames, reference.frames.permute(0, 1, 3, 4, 2).numpy())
    assert np.array_equal(np_out.psi, reference.psi[:, 0].numpy())
    assert np_out.first_frame.shape == (1, 32, 32, 3) and np_out.masked_sketch.shape == (1, 32, 32)
    pil = pipe(sketch(), "white smoke", generator=gen(1), output_type="pil", **SIZE)
    assert len(pil.frames) == 1 and len(pil.frames[0]) == 2 and isinstance(pil.frames[0][0], PIL.Image.Image)
    assert isinstance(pil.psi_image[0], PIL.Image.Image) and isinstance(pil.psi, np.ndarray)
    other_seed = np.stack([np.asarray(f, np.float32) / 255.0 for f in pil.frames[0]])[None]  # (1, F, H, W, 3)
    assert np.abs(other_seed - np_out.frames).max() > 1e-2


def test_classifier_free_guidance_and_negative_prompt(pipe, reference):
    guided = pipe(
        sketch(),
        "white smoke",
        generator=gen(),
        output_type="pt",
        **{**SIZE, "guidance_scale": 7.5},
        negative_prompt="dark",
    )
    assert guided.frames.shape == reference.frames.shape
    assert torch.equal(guided.first_frame, reference.first_frame)  # guidance is the video model's only
    assert (guided.frames - reference.frames).abs().max() > 1e-4


def test_motion_scale_changes_the_video(pipe, reference):
    still = pipe(sketch(), "white smoke", generator=gen(), output_type="pt", motion_scale=0.0, **SIZE)
    assert torch.equal(still.psi, reference.psi)  # ψ is computed the same way ...
    assert (still.frames - reference.frames).abs().max() > 1e-4  # ... but no longer steers the video


def test_erase_mask_makes_the_masked_sketch_and_changes_the_first_frame(pipe, reference):
    erased = pipe(sketch(), "white smoke", erase_mask=erase_right_half(), generator=gen(), output_type="pt", **SIZE)
    assert float(erased.masked_sketch[..., 20:].max()) == 0.0  # right part erased (letterboxed 32 x 21)
    assert torch.equal(erased.masked_sketch[..., :12], reference.masked_sketch[..., :12])
    assert torch.equal(erased.psi, reference.psi)  # ψ comes from the full sketch
    assert (erased.first_frame - reference.first_frame).abs().max() > 1e-4
    assert not torch.equal(erased.frames, reference.frames)  # the (random) first-frame channels pass it on
    # An explicit first-frame sketch equal to the erased sketch gives the same result.
    explicit = pipe(
        sketch(), "white smoke", first_frame_sketch=erased.masked_sketch, generator=gen(), output_type="pt", **SIZE
    )
    assert torch.allclose(explicit.first_frame, erased.first_frame, atol=1e-6)


def test_style_step_feeds_the_video(pipe, reference):
    def invert(image, prompt, generator=None):
        return 1.0 - image

    styled = pipe(sketch(), "white smoke", style=invert, generator=gen(), output_type="pt", **SIZE)
    assert torch.allclose(styled.styled_first_frame, 1.0 - reference.first_frame)
    assert torch.equal(styled.first_frame, reference.first_frame)
    assert (styled.frames - reference.frames).abs().max() > 1e-4


def test_batch_of_sketches_and_prompts(pipe):
    out = pipe([sketch(), 255 - sketch().T], ["white smoke", "black smoke"], generator=gen(), output_type="np", **SIZE)
    assert out.frames.shape == (2, 2, 32, 32, 3) and out.psi.shape == (2, 32, 32)


def test_callback_on_step_end_reaches_the_video_loop(pipe):
    steps = []

    def callback(p, i, t, tensors):
        steps.append(int(t))
        return tensors

    pipe(sketch(), "white smoke", generator=gen(), output_type="latent", callback_on_step_end=callback, **SIZE)
    assert len(steps) == 2 and steps[0] > steps[1]


def test_save_pretrained_round_trips(pipe, reference, tmp_path):
    pipe.save_pretrained(tmp_path)
    index = json.loads((tmp_path / "model_index.json").read_text())
    assert index["_class_name"] == ["pipeline_smoke_video", "SmokeVideoPipeline"]
    assert index["psi_vae"] == ["smoke_video.models.stream_autoencoder", "StreamFunctionAutoencoderKL"]
    assert index["unet"][0].startswith("smoke_video.") and index["motion_control_adapter"][0].startswith(
        "smoke_video."
    )
    with pytest.raises(ValueError, match=r"pipeline_smoke_video\.py[\s\S]*trust_remote_code=True"):
        DiffusionPipeline.from_pretrained(tmp_path)  # diffusers runs the folder's import shim only with the flag
    for loaded in (
        SmokeVideoPipeline.from_pretrained(tmp_path),
        DiffusionPipeline.from_pretrained(tmp_path, trust_remote_code=True),
    ):
        assert type(loaded) is SmokeVideoPipeline
        loaded.set_progress_bar_config(disable=True)
        out = loaded(sketch(), "white smoke", generator=gen(), output_type="pt", **SIZE)
        assert torch.allclose(out.frames, reference.frames, atol=1e-6)


def test_from_config_dict_file_and_seed(tmp_path):
    config = {"preset": "tiny", "psi_vae": {"psi_scale": 4.0}, "psi_unet": {"block_out_channels": [8, 8]}}
    built = SmokeVideoPipeline.from_config(config)
    assert built.psi_vae.config.psi_scale == 4.0 and list(built.psi_unet.config.block_out_channels) == [8, 8]
    assert built.psi_unet.config.in_channels == 8  # psi latent (4) + sketch latent (4)
    (tmp_path / "c.json").write_text(json.dumps(config))
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(config))
    for path in (tmp_path / "c.json", str(tmp_path / "c.yaml")):
        again = SmokeVideoPipeline.from_config(path)
        assert again.psi_vae.config.psi_scale == 4.0
        assert all(torch.equal(a, b) for a, b in zip(again.unet.parameters(), built.unet.parameters()))
    other = SmokeVideoPipeline.from_config("tiny", seed=1)
    assert not torch.equal(
        other.psi_unet.conv_in.weight, SmokeVideoPipeline.from_config("tiny").psi_unet.conv_in.weight
    )


def test_first_frame_stage_may_use_a_finer_latent_than_the_video():
    """The cpu preset's layout: the first-frame LDM on 4x latents, the video on 8x; pixels pass between them."""
    three = {
        "down_block_types": ["DownEncoderBlock2D"] * 3,
        "up_block_types": ["UpDecoderBlock2D"] * 3,
        "block_out_channels": [8, 8, 8],
    }
    finer = SmokeVideoPipeline.from_config({"preset": "tiny", "frame_vae": three, "frame_cond_vae": three})
    finer.set_progress_bar_config(disable=True)
    assert finer.first_frame_pipeline.vae_scale_factor == 4 and finer.video_pipeline.vae_scale_factor == 8
    out = finer(sketch(), "white smoke", generator=gen(), output_type="pt", **SIZE)
    assert out.first_frame.shape == (1, 3, 32, 32) and out.frames.shape == (1, 2, 3, 32, 32)
    with pytest.raises(ValueError, match="multiples of 16"):  # lcm of the stages' VAE x U-Net downsampling
        finer(sketch(), "white smoke", generator=gen(), output_type="pt", **{**SIZE, "height": 24, "width": 24})


# Each stage's recorded guidance: (stage, the combined config entry, its untrained value, the call argument, a
# trained value, the output it changes).
RECORDED_GUIDANCE = [
    ("stream", "psi_guidance_scale", 1.0, "psi_guidance_scale", 2.5, "psi"),
    ("first_frame", "first_frame_guidance_scale", 1.0, "first_frame_guidance_scale", 3.0, "first_frame"),
    ("video", "video_guidance_scale", DEFAULT_VIDEO_GUIDANCE_SCALE, "guidance_scale", 2.0, "frames"),
]


@pytest.mark.parametrize("stage, key, untrained, argument, value, output", RECORDED_GUIDANCE)
def test_guidance_default_comes_from_the_trained_stage(
    pipe, reference, tmp_path, stage, key, untrained, argument, value, output
):
    """A stage folder's `sampling_guidance_scale` (what its training script records) becomes the combined
    pipeline's default for that stage, through `from_config` and `from_pipelines` alike, and is saved with it."""
    assert pipe.config[key] == untrained  # a preset
    trained = getattr(SmokeVideoPipeline.from_config("tiny"), f"{stage}_pipeline")
    trained.register_to_config(sampling_guidance_scale=value)  # as the training's --sampling_guidance_scale saves it
    trained.save_pretrained(tmp_path / stage)
    built = SmokeVideoPipeline.from_config({"pretrained": {stage: str(tmp_path / stage)}})
    views = {name: getattr(built if name == stage else pipe, f"{name}_pipeline") for name in presets.STAGES}
    composed = SmokeVideoPipeline.from_pipelines(views["stream"], views["first_frame"], views["video"])
    for guided in (built, composed):
        assert guided.config[key] == value
        assert getattr(guided, f"{stage}_pipeline").config.sampling_guidance_scale == value
    built.set_progress_bar_config(disable=True)
    size = {k: v for k, v in SIZE.items() if k != argument}
    default = getattr(built(sketch(), "white smoke", generator=gen(), output_type="pt", **size), output)
    told = getattr(
        built(sketch(), "white smoke", generator=gen(), output_type="pt", **size, **{argument: value}), output
    )
    plain = getattr(
        built(sketch(), "white smoke", generator=gen(), output_type="pt", **size, **{argument: 1.0}), output
    )
    assert torch.equal(default, told) and not torch.allclose(default, plain)
    assert torch.equal(plain, getattr(reference, output))  # guidance 1 is the preset's output
    built.save_pretrained(tmp_path / "combined")
    assert SmokeVideoPipeline.from_pretrained(tmp_path / "combined").config[key] == value
    with pytest.raises(ValueError, match=f"{key}: expected a finite number >= 0"):
        SmokeVideoPipeline(**pipe.components, **{key: -1.0})


def test_first_frame_steps_come_from_the_trained_first_frame_stage(pipe, reference, tmp_path):
    """A first-frame stage's `sampling_num_inference_steps` becomes the combined pipeline's first-frame steps."""
    assert pipe.config.first_frame_num_inference_steps is None  # a preset: the LDMs' steps
    stage = SmokeVideoPipeline.from_config("tiny").first_frame_pipeline
    stage.register_to_config(sampling_num_inference_steps=3)  # as train_sketch_ldm --sampling_num_inference_steps 3
    stage.save_pretrained(tmp_path / "first_frame")
    built = SmokeVideoPipeline.from_config({"pretrained": {"first_frame": str(tmp_path / "first_frame")}})
    composed = SmokeVideoPipeline.from_pipelines(pipe.stream_pipeline, built.first_frame_pipeline, pipe.video_pipeline)
    for stepped in (built, composed):
        assert stepped.config.first_frame_num_inference_steps == 3
        assert stepped.first_frame_pipeline.config.sampling_num_inference_steps == 3
    built.set_progress_bar_config(disable=True)
    default = built(sketch(), "white smoke", generator=gen(), output_type="pt", **SIZE)
    told = built(sketch(), "white smoke", generator=gen(), output_type="pt", first_frame_num_inference_steps=3, **SIZE)
    assert torch.equal(default.first_frame, told.first_frame)
    assert not torch.allclose(default.first_frame, reference.first_frame)  # 3 steps, not SIZE's 2
    two = built(sketch(), "white smoke", generator=gen(), output_type="pt", first_frame_num_inference_steps=2, **SIZE)
    assert torch.equal(two.first_frame, reference.first_frame)  # the LDMs' steps: the preset's first frame
    with pytest.raises(
        ValueError, match=r"first_frame_num_inference_steps: expected an integer in \[1, 1000\] or None"
    ):
        built(sketch(), "white smoke", output_type="pt", first_frame_num_inference_steps=0, **SIZE)
    built.save_pretrained(tmp_path / "combined")
    assert SmokeVideoPipeline.from_pretrained(tmp_path / "combined").config.first_frame_num_inference_steps == 3


def test_from_config_loads_pretrained_stage_folders_and_from_pipelines(pipe, tmp_path):
    stream = SmokeVideoPipeline.from_config("tiny", seed=7).stream_pipeline
    stream.save_pretrained(tmp_path / "stream")
    built = SmokeVideoPipeline.from_config({"pretrained": {"stream": str(tmp_path / "stream")}})
    assert torch.equal(built.psi_unet.conv_in.weight, stream.unet.conv_in.weight)
    composed = SmokeVideoPipeline.from_pipelines(stream, pipe.first_frame_pipeline, pipe.video_pipeline)
    assert composed.psi_unet is stream.unet and composed.unet is pipe.unet


def test_real_weight_layout_folders_plug_in(pipe, tmp_path):
    """SD1.5-layout + AnimateDiff folders -> `from_sd15` video stage; saved LDM stages -> `from_pretrained`."""
    parts = build_components("tiny", seed=5)
    sd = tmp_path / "sd15"
    unet2d_config = presets.resolve_config("tiny")["unet"]["unet2d"]
    torch.manual_seed(5)
    UNet2DConditionModel(**unet2d_config).save_pretrained(sd / "unet")
    for name in ("vae", "text_encoder", "tokenizer", "scheduler"):
        parts[name].save_pretrained(sd / name)
    torch.manual_seed(5)
    MotionAdapter(**presets.resolve_config("tiny")["unet"]["motion_adapter"]).save_pretrained(tmp_path / "animatediff")
    pipe.stream_pipeline.save_pretrained(tmp_path / "stream")
    video = MotionControlVideoPipeline.from_sd15(sd, tmp_path / "animatediff", omcm_config={"num_res_blocks": 1})
    stream = SketchToStreamPipeline.from_pretrained(tmp_path / "stream")
    composed = SmokeVideoPipeline.from_pipelines(stream, pipe.first_frame_pipeline, video)
    composed.set_progress_bar_config(disable=True)
    assert torch.equal(composed.vae.encoder.conv_in.weight, parts["vae"].encoder.conv_in.weight)
    out = composed(sketch(), "white smoke", generator=gen(), output_type="pt", **SIZE)
    assert out.frames.shape == (1, 2, 3, 32, 32) and bool(torch.isfinite(out.frames).all())


def test_sd15_preset_is_the_sd15_architecture():
    config = presets.resolve_config("sd15")
    assert config["unet"]["unet2d"]["block_out_channels"] == [320, 640, 1280, 1280]
    assert config["unet"]["unet2d"]["cross_attention_dim"] == config["text_encoder"]["hidden_size"] == 768
    assert config["vae"]["block_out_channels"] == [128, 256, 512, 512]
    assert config["motion_control_adapter"]["channels"] == [320, 640, 1280, 1280]
    assert config["text_encoder"]["num_hidden_layers"] == 12 and config["text_encoder"]["vocab_size"] == 49408


@pytest.mark.parametrize(
    "config, message",
    [
        ("huge", "preset name"),
        ({"preset": "huge"}, "config\\['preset'\\]"),
        ({"unet3d": {}}, "unknown \\['unet3d'\\]"),
        ({"psi_unet": 3}, "dict of keyword arguments"),
        ({"pretrained": {"audio": "x"}}, "expected stages"),
        ({"psi_scheduler": {"_class_name": "NotAScheduler"}}, "diffusers scheduler"),
        (42, "got int"),
    ],
)
def test_bad_configs(config, message):
    with pytest.raises(ValueError, match=message):
        SmokeVideoPipeline.from_config(config)


@pytest.mark.parametrize(
    "args, kwargs, message",
    [
        ((sketch(), ["a", "b"]), {}, "expected 1 prompts"),
        (([sketch(), sketch()], ["a"]), {}, "expected 2 prompts"),
        ((sketch(), "smoke"), {"num_frames": 0}, r"num_frames: expected an integer in \[1, 32\], got 0"),
        ((sketch(), "smoke"), {"num_frames": 33}, r"num_frames: expected an integer in \[1, 32\], got 33"),
        ((sketch(), "smoke"), {"height": 36}, "multiples of"),
        ((sketch(), "smoke"), {"height": 40}, "multiples of 16"),  # fine for the VAEs (8), not for the LDM U-Nets
        ((sketch(), "smoke"), {"output_type": "gif"}, "output_type"),
        ((sketch(), "smoke"), {"first_frame_sketch": sketch(), "erase_mask": sketch()}, "at most one"),
        ((sketch(), "smoke"), {"erase_mask": np.full((40, 60), 255, np.uint8)}, "all erased"),
        ((sketch(), "smoke"), {"erase_mask": np.zeros((60, 40), np.uint8)}, "sketch's size"),
        ((np.full((40, 60), 255, np.uint8), "smoke"), {}, "empty sketch"),
        ((np.full((40, 60), np.nan, np.float32), "smoke"), {}, "NaN"),
        ((np.zeros((2, 2, 2, 40, 60)), "smoke"), {}, "got shape"),
        ((object(), "smoke"), {}, "got object"),
        ((sketch(), 5), {}, "prompt"),
        ((sketch(), "smoke"), {"style": "anime"}, "style"),
    ],
)
def test_bad_call_inputs(pipe, args, kwargs, message):
    call = {**SIZE, **kwargs}
    with pytest.raises(ValueError, match=message):
        pipe(*args, **call)
