"""Training objectives: diffusion targets, the conditional LDM loss, the video loss, MotionCtrl's timestep sampler."""

import pytest
import torch
from diffusers import DDPMScheduler, UNet2DModel

from smoke_video.pipelines.components import build_stage_components
from smoke_video.pipelines.latents import concat_condition
from smoke_video.train.objectives import (
    conditional_ldm_loss,
    denoising_loss,
    latent_weights,
    prediction_target,
    sample_motion_control_timesteps,
    video_loss,
)


def tiny_ldm_unet() -> UNet2DModel:
    """The tiny preset's sketch -> ψ U-Net: 4 latent + 4 condition channels in, 4 out, 8², random weights."""
    return build_stage_components("stream", "tiny", seed=0)["unet"]


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class _Output:
    def __init__(self, sample):
        self.sample = sample


class OracleUNet(torch.nn.Module):
    """Predicts exactly the scheduler's target from z_t (it knows x0): the loss of a perfect denoiser is 0."""

    def __init__(self, scheduler, latents, in_channels=None):
        super().__init__()
        self.scheduler, self.latents = scheduler, latents
        self.config = type("Config", (), {"in_channels": in_channels})()
        self.calls = []

    def forward(self, sample, timesteps, encoder_hidden_states=None, **kwargs):
        self.calls.append(kwargs)
        noisy = sample[:, : self.latents.shape[1]]
        alpha = self.scheduler.alphas_cumprod[timesteps].view(-1, *[1] * (self.latents.ndim - 1))
        noise = (noisy - alpha.sqrt() * self.latents) / (1 - alpha).sqrt()
        return _Output(prediction_target(self.scheduler, self.latents, noise, timesteps))


def test_conditional_ldm_loss_backward_seeded_and_conditioned():
    unet = tiny_ldm_unet()
    latents, cond = torch.randn(2, 4, 8, 8), torch.randn(2, 4, 8, 8)
    loss = conditional_ldm_loss(unet, DDPMScheduler(), latents, cond, generator=gen())
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    assert all(p.grad is not None for p in unet.parameters())
    # Same generator -> same noise and timesteps -> same loss; the condition enters the loss.
    with torch.no_grad():
        again = conditional_ldm_loss(unet, DDPMScheduler(), latents, cond, generator=gen())
        other = conditional_ldm_loss(unet, DDPMScheduler(), latents, cond + 1.0, generator=gen())
        per_sample = conditional_ldm_loss(unet, DDPMScheduler(), latents, cond, generator=gen(), reduction="none")
    assert torch.equal(loss.detach(), again) and not torch.equal(again, other)
    assert per_sample.shape == (2,) and torch.allclose(per_sample.mean(), again)


@pytest.mark.parametrize("prediction_type", ["epsilon", "v_prediction", "sample"])
def test_targets_are_the_schedulers_and_a_perfect_denoiser_scores_zero(prediction_type):
    scheduler = DDPMScheduler(prediction_type=prediction_type)
    latents, noise, t = torch.randn(3, 2, 8, 8), torch.randn(3, 2, 8, 8), torch.tensor([10, 500, 990])
    target = prediction_target(scheduler, latents, noise, t)
    alpha = scheduler.alphas_cumprod[t].view(-1, 1, 1, 1)
    expected = {
        "epsilon": noise,
        "v_prediction": alpha.sqrt() * noise - (1 - alpha).sqrt() * latents,  # Salimans & Ho 2022
        "sample": latents,
    }[prediction_type]
    assert torch.allclose(target, expected, atol=1e-6)
    oracle = OracleUNet(scheduler, latents, in_channels=4)
    loss = conditional_ldm_loss(oracle, scheduler, latents, torch.randn(3, 2, 8, 8), timesteps=t, noise=noise)
    assert float(loss) < 1e-8
    wrong = conditional_ldm_loss(oracle, scheduler, latents + 1.0, torch.randn(3, 2, 8, 8), timesteps=t, noise=noise)
    assert float(wrong) > 1e-3


def test_video_loss_on_5d_latents_passes_conditions_and_fixed_noise_compares():
    scheduler = DDPMScheduler(prediction_type="v_prediction")
    latents = torch.randn(2, 4, 3, 4, 4)  # (B, C, F, h, w)
    oracle = OracleUNet(scheduler, latents)
    noise, t = torch.randn_like(latents), torch.tensor([750, 950])
    loss = video_loss(oracle, scheduler, latents, torch.zeros(2, 5, 8), t, noise=noise, first_frame_latents="ff")
    assert float(loss) < 1e-8 and oracle.calls[-1] == {"first_frame_latents": "ff"}
    per_clip = video_loss(
        OracleUNet(scheduler, latents * 0.5), scheduler, latents, None, t, noise=noise, reduction="none"
    )
    assert per_clip.shape == (2,) and bool((per_clip > 0).all())
    with pytest.raises(ValueError, match="one per clip"):
        video_loss(oracle, scheduler, latents, None, torch.tensor([750]))
    with pytest.raises(ValueError, match=r"\(B, C, F, h, w\)"):
        video_loss(oracle, scheduler, latents[:, :, 0], None, t)


def test_loss_rejects_mismatched_shapes_and_unknown_prediction_type():
    unet = tiny_ldm_unet()
    with pytest.raises(ValueError, match="in_channels"):
        conditional_ldm_loss(unet, DDPMScheduler(), torch.randn(1, 4, 8, 8), torch.randn(1, 3, 8, 8))
    with pytest.raises(ValueError, match="same batch and spatial size"):
        concat_condition(torch.randn(1, 2, 8, 8), torch.randn(1, 2, 4, 4))
    scheduler = DDPMScheduler()
    scheduler.register_to_config(prediction_type="flow")
    with pytest.raises(ValueError, match="prediction_type"):
        prediction_target(scheduler, torch.zeros(1), torch.zeros(1), torch.tensor([1]))


def test_motion_control_timesteps_are_biased_above_the_threshold():
    t = sample_motion_control_timesteps(20000, gen())
    assert t.dtype == torch.int64 and int(t.min()) >= 0 and int(t.max()) <= 999
    high = (t >= 700).float().mean().item()
    assert abs(high - 0.8) < 0.02  # binomial std at n = 20000 is 0.003
    assert len(torch.unique(t[t >= 700])) == 300 and len(torch.unique(t[t < 700])) > 650  # both ranges covered
    assert torch.equal(t, sample_motion_control_timesteps(20000, gen()))
    assert bool((sample_motion_control_timesteps(100, None, p_high=1.0) >= 700).all())
    assert bool((sample_motion_control_timesteps(100, None, threshold=900, p_high=0.0) < 900).all())
    with pytest.raises(ValueError, match="0 < threshold < 1000"):
        sample_motion_control_timesteps(4, None, threshold=1000)


def test_predicted_sample_inverts_each_parametrisation_and_motion_loss_weighs_frame_changes():
    from diffusers import DDPMScheduler

    from smoke_video.train.objectives import motion_loss, predicted_sample, prediction_target

    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(2, 4, 5, 8, 8, generator=g)
    noise = torch.randn(x0.shape, generator=g)
    t = torch.tensor([10, 900])
    for kind in ("epsilon", "v_prediction", "sample"):
        scheduler = DDPMScheduler(prediction_type=kind)
        noisy = scheduler.add_noise(x0, noise, t)
        target = prediction_target(scheduler, x0, noise, t)
        assert torch.allclose(predicted_sample(scheduler, noisy, target, t), x0, atol=1e-3), kind
    static = x0[:, :, :1].expand_as(x0)
    assert motion_loss(static, static) == 0  # no change, no loss, whatever the appearance
    shifted = static + torch.arange(5.0).view(1, 1, 5, 1, 1)  # frames that change by 1 per frame
    assert motion_loss(shifted, static) == pytest.approx(1.0)
    assert motion_loss(static + 3.0, static) == 0  # an appearance error is not a motion error


def test_weighted_denoising_loss_is_each_samples_weighted_mean():
    g = torch.Generator().manual_seed(0)
    prediction, target = torch.randn(2, 4, 8, 8, generator=g), torch.randn(2, 4, 8, 8, generator=g)
    ones = torch.ones(2, 1, 8, 8)
    assert torch.allclose(denoising_loss(prediction, target, weights=ones), denoising_loss(prediction, target))
    assert torch.allclose(denoising_loss(prediction, target, weights=3 * ones), denoising_loss(prediction, target))
    only_corner = torch.full((2, 1, 8, 8), 1e-9)
    only_corner[:, :, :2, :2] = 1.0  # all the weight on a 2x2 corner: the loss is that corner's MSE
    corner = ((prediction - target)[:, :, :2, :2] ** 2).flatten(1).mean(1)
    assert torch.allclose(denoising_loss(prediction, target, "none", only_corner), corner, rtol=1e-5)
    with pytest.raises(ValueError, match=r"expected weights \(B, 1, \*spatial\)"):
        denoising_loss(prediction, target, weights=torch.ones(2, 4, 8, 8))
    # pixel weights -> the latent grid: the mean over each latent's pixels
    pixels = torch.zeros(1, 1, 8, 8)
    pixels[:, :, :4, :4] = 4.0
    assert torch.equal(latent_weights(pixels, (2, 2)), torch.tensor([[[[4.0, 0.0], [0.0, 0.0]]]]))
