"""One configuration source: the STAGES table, presets, per-stage builders, from_preset / from_config round trips."""

import inspect
import json
import subprocess
import sys

import pytest
import torch
from diffusers import DiffusionPipeline

from smoke_video.models.unet_motion_control import MOTION_CONTROL_TIMESTEP_THRESHOLD
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import (
    build_components,
    build_scheduler,
    build_stage_components,
    build_video_base,
    build_video_unet,
)
from smoke_video.pipelines.pipeline_motion_control_video import MotionControlVideoPipeline
from smoke_video.pipelines.pipeline_sketch_ldm import SketchToFirstFramePipeline, SketchToStreamPipeline
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _modules(pipe: DiffusionPipeline) -> dict[str, torch.nn.Module]:
    return {k: v for k, v in pipe.components.items() if isinstance(v, torch.nn.Module)}


def _init_components(cls: type) -> list[str]:
    """The required `__init__` keywords, in order."""
    parameters = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return [p.name for p in parameters if p.default is inspect.Parameter.empty]


def test_stages_table_matches_the_stage_pipelines_and_the_combined_one():
    classes = {"stream": SketchToStreamPipeline, "first_frame": SketchToFirstFramePipeline}
    classes["video"] = MotionControlVideoPipeline
    for stage, cls in classes.items():
        assert list(presets.STAGES[stage].keys) == _init_components(cls)
    assert list(presets.COMPONENT_KEYS) == _init_components(SmokeVideoPipeline)
    assert "preset_config" in inspect.signature(SmokeVideoPipeline.__init__).parameters
    assert len(presets.COMPONENT_KEYS) == len(set(presets.COMPONENT_KEYS))


@pytest.mark.parametrize("name", sorted(presets.PRESETS))
def test_a_resolved_config_resolves_to_itself(name):
    resolved = presets.resolve_config(name)
    assert resolved["preset"] == name and set(resolved) == {"preset", *presets.COMPONENT_KEYS}
    assert presets.resolve_config(resolved) == resolved
    assert presets.resolve_config(json.loads(json.dumps(resolved))) == resolved  # survives model_index.json
    # One schedule for every stage (cpu's first frame samples it with DDPM, the test below); the threshold is the
    # model's (not restated by the preset).
    without_class = [
        {k: v for k, v in resolved[key].items() if k != "_class_name"}
        for key in ("psi_scheduler", "frame_scheduler", "scheduler")
    ]
    assert all(entry == without_class[0] for entry in without_class)
    assert resolved["psi_scheduler"] == resolved["scheduler"]
    assert "motion_control_timestep_threshold" not in resolved["unet"]


def test_overrides_do_not_leak_between_stages():
    resolved = presets.resolve_config({"psi_unet": {"layers_per_block": 3}})
    assert resolved["psi_unet"]["layers_per_block"] == 3 and resolved["frame_unet"]["layers_per_block"] == 1
    assert presets.resolve_config("tiny")["psi_unet"]["layers_per_block"] == 1


def test_stage_builders_give_the_combined_pipelines_weights():
    combined = build_components("tiny", seed=4)
    for stage, spec in presets.STAGES.items():
        parts = build_stage_components(stage, "tiny", seed=4)
        assert list(parts) == list(spec.keys)
        for key in spec.keys:
            if isinstance(parts[key], torch.nn.Module):
                assert _same_weights(parts[key], combined[spec.prefix + key]), (stage, key)
    # The video U-Net's base models: spatial layers are the image U-Net's, temporal ones the motion adapter's.
    unet2d, motion_adapter = build_video_base("tiny", seed=4)
    unet = combined["unet"]
    assert torch.equal(unet.down_blocks[0].resnets[0].conv1.weight, unet2d.down_blocks[0].resnets[0].conv1.weight)
    assert torch.equal(
        unet.down_blocks[1].motion_modules[0].proj_in.weight,
        motion_adapter.down_blocks[1].motion_modules[0].proj_in.weight,
    )
    assert unet.config.motion_control_timestep_threshold == MOTION_CONTROL_TIMESTEP_THRESHOLD


def test_condition_channels_init_is_an_explicit_preset_option():
    latent = 4
    random_unet = build_video_unet("tiny")  # the presets' default: random, like every other weight
    assert random_unet.conv_in.weight[:, latent:].abs().sum() > 0
    zero_unet = build_video_unet({"unet": {"condition_channels_init": "zeros"}})  # PIA / AnimateDiff style
    assert not zero_unet.conv_in.weight[:, latent:].any()
    assert torch.equal(zero_unet.conv_in.weight[:, :latent], random_unet.conv_in.weight[:, :latent])
    # Zero condition channels: the first frame cannot change the prediction yet.
    g = torch.Generator().manual_seed(0)
    sample, text = torch.randn(1, 4, 2, 8, 8, generator=g), torch.randn(2, 5, 32, generator=g)
    first = torch.randn(1, 4, 8, 8, generator=g)
    with torch.no_grad():
        with_first = zero_unet(sample, 500, text, first_frame_latents=first).sample
        without = zero_unet(sample, 500, text, first_frame_latents=None).sample
        random_with = random_unet(sample, 500, text, first_frame_latents=first).sample
        random_without = random_unet(sample, 500, text, first_frame_latents=None).sample
    assert (with_first - without).abs().max() < 1e-5 < (random_with - random_without).abs().max()
    with pytest.raises(ValueError, match="condition_channels_init"):
        presets.resolve_config({"unet": {"condition_channels_init": "ones"}})


@pytest.fixture(scope="module")
def pipe() -> SmokeVideoPipeline:
    return SmokeVideoPipeline.from_preset("tiny", seed=2)


def test_from_config_of_a_pipelines_own_config_round_trips(pipe, tmp_path):
    assert pipe.config.preset_config["seed"] == 2 and pipe.config.preset_config["preset"] == "tiny"
    again = SmokeVideoPipeline.from_config(pipe.config)
    mine, theirs = _modules(pipe), _modules(again)
    assert mine.keys() == theirs.keys() and all(_same_weights(mine[k], theirs[k]) for k in mine)
    # The record survives save_pretrained / from_pretrained (model_index.json), so the round trip does too.
    pipe.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "model_index.json").read_text())["preset_config"]["seed"] == 2
    loaded = SmokeVideoPipeline.from_pretrained(tmp_path)
    assert loaded.config.preset_config == pipe.config.preset_config
    rebuilt = SmokeVideoPipeline.from_config(loaded.config, seed=3)  # an explicit seed wins
    assert not _same_weights(rebuilt.psi_unet, pipe.psi_unet)


def test_documented_from_config_call_is_from_preset():
    a, b = SmokeVideoPipeline.from_config("tiny"), SmokeVideoPipeline.from_preset("tiny")
    assert _same_weights(a.unet, b.unet) and a.config.preset_config == b.config.preset_config
    seeded = SmokeVideoPipeline.from_preset({"preset": "tiny", "seed": 2})
    assert _same_weights(seeded.unet, SmokeVideoPipeline.from_preset("tiny", seed=2).unet)
    with pytest.raises(ValueError, match=r"config\['seed'\]: expected an integer >= 0"):
        SmokeVideoPipeline.from_preset("tiny", seed=-1)
    with pytest.raises(ValueError, match="expected only config and seed"):
        SmokeVideoPipeline.from_config("tiny", return_unused_kwargs=True)


def test_from_config_of_a_composed_pipeline_says_what_is_missing(pipe):
    composed = SmokeVideoPipeline.from_pipelines(pipe.stream_pipeline, pipe.first_frame_pipeline, pipe.video_pipeline)
    assert composed.config.preset_config is None and composed.unet is pipe.unet
    with pytest.raises(ValueError, match="records its preset_config"):
        SmokeVideoPipeline.from_config(composed.config)


def test_generate_cli_lists_the_preset_table_without_importing_torch():
    code = (
        "import sys; from smoke_video.cli import generate; from smoke_video.pipelines import presets; "
        "assert generate.PRESETS is presets.PRESETS; assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_the_cpu_first_frame_samples_ancestrally_on_the_same_schedule():
    """cpu's `frame_scheduler` is DDPM (measured better for the shipped first frame); its betas, spacing and offset
    are every other stage's, so training (always DDPM's forward process) and sampling share one schedule."""
    config = presets.resolve_config("cpu")
    scheduler = build_scheduler(config["frame_scheduler"])
    assert type(scheduler).__name__ == "DDPMScheduler"
    ddim = build_scheduler(config["scheduler"])
    for key in ("beta_start", "beta_end", "beta_schedule", "timestep_spacing", "steps_offset", "num_train_timesteps"):
        assert scheduler.config[key] == ddim.config[key], key
    assert type(build_scheduler(presets.resolve_config("tiny")["frame_scheduler"])).__name__ == "DDIMScheduler"
