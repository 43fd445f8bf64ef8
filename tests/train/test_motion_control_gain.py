"""The motion-control gain G: exactly 1 for a zero-initialised OMCM, below 1 once the OMCM has learned its clips."""

import pytest
import torch
from diffusers import DDIMScheduler

from smoke_video.models.motion_control_adapter import MotionControlAdapter
from smoke_video.pipelines import presets
from smoke_video.pipelines.components import build_stage_components
from smoke_video.sim.dataset_reader import SmokeDataset
from smoke_video.train.motion_control_gain import (
    GainWindows,
    epsilon_from_prediction,
    motion_control_gain,
    other_clip_index,
    prepare_gain_windows,
)
from smoke_video.train.objectives import sample_motion_control_timesteps, video_loss


MOTION_GAIN = 10.0  # how much the overfit test amplifies its two clips' motion (see that test)


def tiny_config() -> dict:
    return presets.tiny_config()["motion_control_adapter"]


@pytest.fixture(scope="module")
def parts():
    components = build_stage_components("video", "tiny", seed=0)
    torch.manual_seed(0)
    adapter = MotionControlAdapter(**tiny_config(), zero_output_convs=True)
    return components, adapter


@pytest.fixture(scope="module")
def windows(micro_dataset, parts):
    components, _ = parts
    dataset = SmokeDataset(micro_dataset, "video", "train", window_step=3)  # 4 train scenes x 2 windows
    return prepare_gain_windows(
        dataset, components["vae"], components["tokenizer"], components["text_encoder"], "psi_image", max_windows=8
    )


def test_other_clip_is_another_scene_when_there_is_one():
    other = other_clip_index(["a", "a", "b", "b", "c"]).tolist()
    scenes = ["a", "a", "b", "b", "c"]
    assert all(scenes[j] != scenes[i] for i, j in enumerate(other))
    assert other_clip_index(["a", "a", "a", "a"]).tolist() == [2, 3, 0, 1]  # one scene: another time of it
    with pytest.raises(ValueError, match="expected >= 2 windows"):
        other_clip_index(["a"])


def test_epsilon_from_prediction_inverts_each_parametrisation():
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(2, 4, 3, 4, 4, generator=g), torch.randn(2, 4, 3, 4, 4, generator=g)
    for kind in ("epsilon", "v_prediction", "sample"):
        scheduler = DDIMScheduler(prediction_type=kind)
        t = torch.tensor([850])
        noisy = scheduler.add_noise(x0, eps, t)
        target = {"epsilon": eps, "v_prediction": scheduler.get_velocity(x0, eps, t), "sample": x0}[kind]
        torch.testing.assert_close(epsilon_from_prediction(scheduler, target, noisy, 850), eps, atol=1e-4, rtol=1e-4)


def test_a_zero_initialised_omcm_has_gain_exactly_one(parts, windows):
    components, adapter = parts
    result = motion_control_gain(components["unet"], adapter, components["scheduler"], windows, seeds=(0, 1))
    assert result["motion_control_gain"] == 1.0 and result["output_change"] == 0.0
    assert result["gain_windows"] == 8 and result["gain_scenes"] == 4 and result["gain_seeds"] == 2
    assert result["loss_own"] == result["loss_other"] > 0
    assert result["gain_vs_off"] == 1.0 and result["loss_off"] == result["loss_own"]  # zero OMCM = no OMCM


def test_gain_drops_below_one_when_the_omcm_overfits_its_clips(parts, windows):
    """The injection path learns: 80 adapter-only steps on two clips make own ψ denoise better than the other's.

    v-prediction and unit-std latents (a trained VAE's measured `scaling_factor`; the random tiny VAE's latents
    have std 0.03) make the clip's content matter at t >= 700 (in ε units x0 is scaled by ᾱ/(1−ᾱ)).

    ψ can only tell the U-Net how a clip moves (its frame 0 is in the first-frame channels), and the micro data's
    clips barely move: their latents change from frame 0 by 7 % of the latents' std. On them as they are, G stays
    at 0.998 (this test's former xfail); with each clip's motion amplified 10x around its frame 0, as here, G is
    0.77 after 80 steps (a random default-initialised adapter gives 1.000 ± 0.001). So the injection path learns,
    and how much G can drop is bounded by how much the clips move.
    """
    components, _ = parts
    unet = components["unet"]
    scheduler = DDIMScheduler.from_config(components["scheduler"].config, prediction_type="v_prediction")
    pick = [0, len(windows) - 1]  # two clips of two scenes
    assert windows.scenes[pick[0]] != windows.scenes[pick[1]]
    scale = 1.0 / float(windows.latents.std())
    still = windows.latents[pick][:, :, :1]
    moving = still + MOTION_GAIN * (windows.latents[pick] - still)  # (2, C, F, h, w): the motion amplified
    clips = GainWindows(
        latents=moving * scale,
        first_frame_latents=windows.first_frame_latents[pick] * scale,
        prompt_embeds=windows.prompt_embeds[pick],
        conditions=windows.conditions[pick],
        other=torch.tensor([1, 0]),
        scenes=[windows.scenes[i] for i in pick],
    )
    before = {k: v.clone() for k, v in unet.state_dict().items()}
    unet.requires_grad_(False)
    torch.manual_seed(1)
    adapter = MotionControlAdapter(**tiny_config(), zero_output_convs=True).train()
    optimizer = torch.optim.AdamW(adapter.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    frames = clips.latents.shape[2]
    for _ in range(80):
        loss = video_loss(
            unet,
            scheduler,
            clips.latents,
            clips.prompt_embeds.repeat_interleave(frames, dim=0),
            sample_motion_control_timesteps(len(clips), g),
            noise=torch.randn(clips.latents.shape, generator=g),
            first_frame_latents=clips.first_frame_latents,
            motion_control_features=adapter(clips.conditions),
            motion_control_timestep_threshold=0,
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    result = motion_control_gain(unet, adapter, scheduler, clips, seeds=(0, 1))
    assert result["motion_control_gain"] < 0.9, result
    assert all(value < 0.9 for value in result["gain_per_timestep"].values())
    assert result["gain_vs_off"] < 0.95, result  # its own ψ helps, not only another clip's hurts
    torch.manual_seed(2)
    untrained = motion_control_gain(unet, MotionControlAdapter(**tiny_config()), scheduler, clips, seeds=(0, 1))
    assert abs(untrained["motion_control_gain"] - 1.0) < 0.01  # a random condition path is no gain
    assert all(torch.equal(v, unet.state_dict()[k]) for k, v in before.items())  # the base stayed frozen
