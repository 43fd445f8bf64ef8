"""A short overfit: two prompts, one masked sketch -> the generated first frame takes the colours its prompt names.

The first-frame stage of the `tiny` preset (its own text encoder, trained jointly, and U-Net) learns two frames that
share the masked sketch - red smoke on white and blue smoke on black - so only the prompt can tell them apart. The
autoencoder is fitted to the two frames first (a random one decodes every latent to the same grey, and a colour
check through it would mean nothing); colours are compared with its reconstructions, the best the stage can reach.
v-prediction: the prompt decides the frame at high t, where the ε loss hardly weighs the clean frame (with ε, 60-150
steps in several settings - lr 1e-3 to 1e-2, text encoder trained, only its projection, frozen - still gave both
prompts red-on-white samples; this setting with v-prediction separates them within 100 steps).
"""

import torch
from diffusers import AutoencoderKL, DDIMScheduler, DDPMScheduler

from smoke_video.pipelines.components import build_stage_components
from smoke_video.pipelines.latents import scale_latents
from smoke_video.pipelines.pipeline_sketch_ldm import (
    SketchToFirstFramePipeline,
    pooled_prompt_embeds,
    tokenize_prompts,
)
from smoke_video.train.objectives import conditional_ldm_loss


PROMPTS = ["thick red smoke, white background", "thin blue smoke, black background"]
SIZE = 16


def _frame(smoke: tuple, background: tuple) -> torch.Tensor:
    image = torch.tensor(background).view(3, 1, 1).expand(3, SIZE, SIZE).clone()
    image[:, 4:12, 4:12] = torch.tensor(smoke).view(3, 1, 1)
    return image  # (3, H, W) in [0, 1]


def _autoencoder(channels: int) -> AutoencoderKL:
    torch.manual_seed(0)
    return AutoencoderKL(
        in_channels=channels, out_channels=channels, block_out_channels=[8, 8], latent_channels=4,
        down_block_types=["DownEncoderBlock2D"] * 2, up_block_types=["UpDecoderBlock2D"] * 2,
        norm_num_groups=2, layers_per_block=1,
    )  # fmt: skip


def test_the_generated_first_frame_moves_to_the_colours_of_its_prompt():
    torch.manual_seed(0)
    frames = torch.stack([_frame((0.9, 0.1, 0.1), (1.0, 1.0, 1.0)), _frame((0.1, 0.2, 0.9), (0.0, 0.0, 0.0))])
    masked_sketch = torch.zeros(2, 1, SIZE, SIZE)
    masked_sketch[:, :, 7:9, 2:14] = 1.0  # the same for both: only the prompt differs

    # 1. The stage: tiny preset's text encoder, tokenizer and U-Net; an autoencoder fitted to the two frames.
    components = build_stage_components("first_frame", "tiny", seed=0)
    vae, cond_vae = _autoencoder(3), _autoencoder(1)
    optimizer = torch.optim.Adam(vae.parameters(), lr=1e-2)
    for _ in range(60):
        loss = (vae(frames * 2 - 1).sample - (frames * 2 - 1)).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    vae.requires_grad_(False)
    with torch.no_grad():
        mean = vae.encode(frames * 2 - 1).latent_dist.mean
        vae.register_to_config(scaling_factor=float(1 / mean.std()))  # measured, as train_autoencoder does
        references = ((vae.decode(mean).sample + 1) / 2).clamp(0, 1).mean(dim=(2, 3))  # (2, 3) mean RGB
    assert (references[0] - references[1]).norm() > 0.5  # the autoencoder keeps the two colours apart
    scheduler = {k: v for k, v in components["scheduler"].config.items() if not k.startswith("_")}
    components.update(
        vae=vae,
        cond_vae=cond_vae,
        scheduler=DDIMScheduler.from_config({**scheduler, "prediction_type": "v_prediction"}),
    )
    pipe = SketchToFirstFramePipeline(**components)
    pipe.set_progress_bar_config(disable=True)
    with torch.no_grad():
        latents, cond_latents = scale_latents(vae, mean), pipe.encode_condition(masked_sketch)

    def colour_distances() -> torch.Tensor:
        """(prompt, reference) distances of the generated frames' mean RGB to the two references."""
        with torch.no_grad():
            images = pipe(
                cond_latents=cond_latents,
                prompt=PROMPTS,
                num_inference_steps=10,
                generator=torch.Generator().manual_seed(0),
                output_type="pt",
            ).images
        return torch.cdist(images.mean(dim=(2, 3)), references)

    before = colour_distances()

    # 2. A few dozen steps of the training objective, text encoder and U-Net together (train_first_frame_ldm's loop).
    noise_scheduler = DDPMScheduler.from_config(pipe.scheduler.config)
    parameters = [*pipe.unet.parameters(), *pipe.text_encoder.parameters()]
    optimizer = torch.optim.AdamW(parameters, lr=3e-3)
    input_ids = tokenize_prompts(pipe.tokenizer, PROMPTS).repeat(4, 1)
    for _ in range(80):
        loss = conditional_ldm_loss(
            pipe.unet,
            noise_scheduler,
            latents.repeat(4, 1, 1, 1),
            cond_latents.repeat(4, 1, 1, 1),
            class_labels=pooled_prompt_embeds(pipe.text_encoder, input_ids),
        )
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    after = colour_distances()
    own, other = after.diagonal(), after.flip(1).diagonal()
    assert (own < other).all(), after  # each frame is nearer its own prompt's colours than the other's
    assert (own < before.diagonal()).all(), (before, after)  # ... and moved toward them
    assert (own < 0.25 * other).all(), after
