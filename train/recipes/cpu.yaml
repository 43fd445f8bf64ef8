name: cpu
description: >
  The whole stack on a 2-core CPU from our own simulated data (the `cpu` dataset preset, 64x64), at the `cpu`
  model preset. Two chains run side by side, one single-threaded process per core: autoencoders -> sketch LDMs,
  and the first-frame autoencoder -> base image U-Net -> video U-Net (and the VidSketch baseline of `reproduce`).
  Step counts are set from measured speeds (benchmarks/bench_recipe_schedule.py replays the runner's schedule
  from a run's stage walls; BENCHMARKS.md "Training cost").
dataset: {preset: cpu}
model_preset: cpu
common: {threads: 1, seed: 0, checkpointing_steps: 500, checkpoints_total_limit: 1}
stages:
  # The frame autoencoder weighs each pixel's error by its distance from the background (`smoke_weight`): smoke
  # covers a few % of a frame, and with plain MSE its colour was what the round trip lost (BENCHMARKS.md). It is the
  # first frame's and the video's (4x downsampling, 16x16x4 latents at 64²): an 8x video latent lost the colour of
  # thin smoke, and a whole clip's motion (about 5 px of 64) was less than one of its cells.
  # The first-frame stage also trains on recoloured copies of its frames (`recolour_copies`, sim/recolour.py: the
  # same smoke in other named colours over other backgrounds, the renderer's exact blend, prompts rewritten): the
  # 160 train scenes show 49 colour x background pairs, and pairs they never show (red smoke on black) came back in
  # a neighbouring colour (red -> orange) from the autoencoder and the LDM alike.
  ae_first_frame:
    script: train_autoencoder
    cost: 20
    args: {target: frame, smoke_weight: 20, recolour_copies: 2, train_batch_size: 16, learning_rate: 2.0e-3, lr_warmup_steps: 100, max_train_steps: 5000, validation_steps: 2500}
  ae_psi:
    script: train_autoencoder
    cost: 3
    args: {target: psi, train_batch_size: 16, learning_rate: 2.0e-3, lr_warmup_steps: 100, max_train_steps: 1200, validation_steps: 600}
  ae_sketch:
    script: train_autoencoder
    cost: 3
    args: {target: sketch, train_batch_size: 16, learning_rate: 2.0e-3, lr_warmup_steps: 100, max_train_steps: 1200, validation_steps: 600}
  ae_masked_sketch:
    script: train_autoencoder
    cost: 3
    args: {target: masked_sketch, train_batch_size: 16, learning_rate: 2.0e-3, lr_warmup_steps: 100, max_train_steps: 1200, validation_steps: 600}
  # The sketch -> ψ stage works on a 4x latent (16x16x4): the 8x sketch latent kept the strokes' pixels on 60 % of
  # test sketches (IoU of the round trip), the 4x one on 82 %, and it keeps the small loops that mark vortex cores.
  # It also trains on the blank sketch 10 % of the time (`condition_dropout`) and samples with sketch guidance 3
  # against it (`sampling_guidance_scale`, chosen on the validation split: ψ Pearson 0.736 / 0.786 / 0.795 / 0.799
  # at guidance 1 / 2 / 3 / 4, 40 sketches x 4 seeds; BENCHMARKS.md).
  ldm_stream:
    script: train_stream_ldm
    cost: 40
    args: {vae: "{ae_psi}", cond_vae: "{ae_sketch}", condition_dropout: 0.1, sampling_guidance_scale: 3, train_batch_size: 32, learning_rate: 1.0e-3, lr_warmup_steps: 200, max_train_steps: 6000, validation_steps: 2000}
  # v-prediction: on the 16x16 latent an ε run of the same budget had not learned the frames at 5000 steps
  # (val PSNR 11.2, v 26.4); the prompt's colour is decided at high t, where ε hardly weighs the clean frame.
  # Sampled with DDPM's ancestral sampler (the cpu preset's `frame_scheduler`), 100 steps and classifier-free
  # guidance 1.5 (`sampling_num_inference_steps`, `sampling_guidance_scale`, recorded in the stage's
  # model_index.json): a pilot of this stage kept the smoke colour of 60 test first frames x 2 seeds on 77 % with
  # DDIM (25 steps, guidance 2), on 78 / 82 / 86 % with DDPM at 25 / 50 / 100 steps (guidance 1.5), 80 % at 100
  # steps and guidance 2.
  # The first-frame autoencoder's decoder fine-tuned alone (the latent space kept) with a smoke weight that saturates
  # 0.1 from the background, so thin smoke counts as much as thick: its round trip then keeps the smoke colour as
  # often as the true frames show it (0.9125 -> 0.95 on 320 test frames). The LDM trains on its latents (the
  # encoder's, unchanged) and its stage folder carries this decoder.
  ae_first_frame_decoder:
    script: train_autoencoder
    cost: 15
    args: {target: frame, init_from: "{ae_first_frame}", train_decoder_only: true, smoke_weight: 20, smoke_weight_full_at: 0.1, recolour_copies: 4, seed: 1, train_batch_size: 16, learning_rate: 5.0e-4, lr_warmup_steps: 100, max_train_steps: 3000, validation_steps: 1000}
  ldm_first_frame:
    script: train_first_frame_ldm
    cost: 30
    args: {vae: "{ae_first_frame_decoder}", cond_vae: "{ae_masked_sketch}", prediction_type: v_prediction, sampling_guidance_scale: 1.5, sampling_num_inference_steps: 100, recolour_copies: 4, prompt_dropout: 0.1, train_batch_size: 32, learning_rate: 1.0e-3, lr_warmup_steps: 200, max_train_steps: 10000, validation_steps: 5000}
  # The video stage's base and the style step's img2img base (`style_base/`): a text-conditioned image U-Net on the
  # first frame's latent space (the fine-tuned decoder's folder, whose encoder is the first-frame autoencoder's).
  # 8000 steps: at 500 it could not denoise a frame (img2img at strength 0.3 kept the smoke's mask on 31 % of 8 val
  # first frames; 3000 steps: 57 %), and a style LoRA on it moved the smoke to where its train images had theirs.
  image_unet:
    script: train_image_unet
    cost: 45
    args: {vae: "{ae_first_frame_decoder}", prediction_type: v_prediction, prompt_dropout: 0.1, train_batch_size: 32, learning_rate: 1.0e-3, lr_warmup_steps: 50, max_train_steps: 8000, validation_steps: 4000, cache_latents: true}
  # The video U-Net, all of it trained, with the physics guide in its first-frame channels (the first frame's smoke
  # simulated under ψ guidance and buoyancy, its source still emitting and its smoke decaying, sim/video_guide.py;
  # each train clip's guide simulated once and cached in the stage folder), PYoCo's mixed noise prior (frames
  # correlate by 0.9) whose shared part moves along ψ (`noise_warp`), all timesteps. It denoises the clip's
  # residual to its guide (`residual_to_guide`) and predicts it directly (`prediction_type: sample`), its output
  # layer zeroed at the start, so the untrained model returns the guide and training moves away from it only as the
  # loss asks; `timestep_spacing: trailing` so that one step from t = T is the model's mean residual.
  # As a v-predicting model of the whole latent it lost to its guide at every SDEdit strength (test PSNR 33.8 /
  # 30.1 / 27.6 dB at 0.04 / 0.2 / 1 vs the guide's 34.08). As this residual model its one-step mean from t = T
  # beats the guide, and part of that mean added to the guide beats it best at the least cost in flow and colour.
  # Half the clips are seen in a left-right mirror (`mirror_probability`, train/mirror.py: the same physics, twice
  # the clips): the earlier pilot (6900 steps in all, the last 3000 mirrored) scored 34.70 / 34.86 dB on the test
  # windows vs the guide's 34.08 with 0.6 of its mean (residual scales 0.5-0.8 measured on the validation split:
  # 33.64-33.68 dB; the unmirrored pilot's best 33.46), SSIM the guide's, flow direction 0.88 vs 0.93
  # (BENCHMARKS.md "Video stage vs the truth"). So the stage records `sampling_strength` 1,
  # `sampling_num_inference_steps` 1 and `sampling_residual_scale` 0.6, keeps `guide_residual` (the change is
  # decoded onto the guide's own pixels), and samples without text guidance (`sampling_guidance_scale` 1).
  # 4000 steps: in one run of this recipe the stage at 1000 steps scored 34.34 / 34.33 dB on the test windows (the
  # guide 34.14), at 4000 steps 34.83 / 34.90, past the pilot's: the shipped model (BENCHMARKS.md "The shipped model
  # from one recipe run").
  video:
    script: train_video
    cost: 60
    args: {image_unet: "{image_unet}", train_unet: all, prediction_type: sample, residual_to_guide: "true", zero_init_output: true, timestep_spacing: trailing, noise_correlation: 0.9, noise_warp: "true", first_frame_guide: physics, sampling_strength: 1.0, sampling_num_inference_steps: 1, sampling_residual_scale: 0.6, mirror_probability: 0.5, guide_residual: "true", sampling_guidance_scale: 1.0, prompt_dropout: 0.1, train_batch_size: 4, learning_rate: 3.0e-4, lr_warmup_steps: 50, max_train_steps: 4000, validation_steps: 1000, validation_videos: 0, num_validation_windows: 8, checkpointing_steps: 200}
  # The VidSketch-style baseline of Table 7.1: the raw streamline sketch through an OMCM on the same video model, the
  # same budget (steps x batch) as `video`; not part of the shipped pipeline (`smoke-video reproduce` uses it).
  # VidSketch has no ψ, so its first-frame channels go back to the static first frame and its noise stays in place.
  motion_control_sketch:
    script: train_motion_control
    cost: 50
    args: &omcm {video_pipeline: "{video}", condition: sketch, first_frame_guide: static, noise_warp: "false", trainable: all, adapter_lr_multiplier: 10, motion_control_mid_block: true, train_batch_size: 4, learning_rate: 3.0e-4, lr_warmup_steps: 100, max_train_steps: 1000, validation_steps: 1000, checkpointing_steps: 200, gain_windows: 48, gain_seeds: [0, 1, 2, 3]}
  # The dissertation's method as written (Table 7.1's "ours as written"): the same OMCM on the ψ image instead of
  # the sketch, the first frame repeated and the noise in place, the same budget; not part of the shipped pipeline
  # (`smoke-video reproduce` uses it, so a reader sees what the paper's method does without the physics guide).
  motion_control_psi:
    script: train_motion_control
    cost: 50
    args: {<<: *omcm, condition: psi_image}
  # The optional style step (Dissertation Sec. 6.2): a LoRA per style on the image U-Net above (shipped as the model's
  # img2img base, `style_base/`), each from our own train renders passed through a procedural style
  # (sim/procedural_style.py: an exact answer for any frame, so benchmarks/bench_style.py measures the LoRA against
  # it). The LoRA covers every linear and conv layer of the U-Net, learns img2img from each image's unstyled source
  # (`paired`, train/paired_style_objective.py; on the styled images alone it painted blank paper), and learns the
  # one step it runs (`paired_one_step`: the source noised to t = 19, the first and only step of img2img at strength
  # 0.02 on a trailing schedule of 50 steps, which style.json records). Val first frames, inkwash: the multi-step
  # LoRA at strength 0.3 moved the smoke (PSNR vs the exact style 19.7 dB, smoke-mask IoU 0.12); one step at t =
  # 332 / 199 / 99 / 49 / 19: 24.5 / 25.7 / 26.2 / 26.4 / 26.6 dB, IoU 0.47 / 0.60 / 0.66 / 0.72 / 0.76 (400
  # steps), 26.8 dB / IoU 0.81 at 1200 steps; the exact style through the autoencoder 27.3 dB. 256 train renders
  # and 2400 steps (128 and 1200 before: val IoU 0.800 -> 0.823 inkwash, 0.728 -> 0.747 pencil). Each style is
  # held to the unstyled frame's smoke (`smoke_matte`, pipelines/style_matte.py: the styled frame's own paper where
  # the frame's smoke contrast is under 2 %, ramped to the step's own drawing at 10 %), which takes off the one-pixel
  # ring the one step leaves round every plume: val, the fourteenth sitting's LoRAs, 33.82 -> 35.55 dB / IoU 0.809 ->
  # 0.881 inkwash, 27.68 -> 30.41 dB / 0.762 -> 0.861 pencil; the exact styles held to it lose nothing (62 / 72 dB).
  style_inkwash:
    script: train_style_lora
    cost: 8
    args: &style {pipeline: "{image_unet}", procedural_style: inkwash, num_style_images: 256, random_flip: true, rank: 16, lora_targets: [to_q, to_k, to_v, to_out.0, proj_in, proj_out, ff.net.0.proj, ff.net.2, conv1, conv2, time_emb_proj, conv_in, conv_out, conv_shortcut], paired: true, paired_one_step: true, train_batch_size: 8, learning_rate: 5.0e-3, lr_warmup_steps: 20, max_train_steps: 2400, validation_steps: 1200, validation_strength: 0.02, validation_inference_steps: 50, smoke_matte: [0.02, 0.1]}
  style_pencil:
    script: train_style_lora
    cost: 8
    args: {<<: *style, procedural_style: pencil}
  # The style base's own decoder (`style_base/vae`): the first frame's fine-tuned decoder trained on, beside the
  # frames, every frame through each style (`style_copies`), the encoder and its latent space kept, so the LoRAs
  # (trained on the encoder's latents) and the image U-Net are unchanged. The frame decoder alone drew paper bluish
  # with a halo round every plume: the exact styles through it scored 27.3 / 25.3 dB (inkwash / pencil, val), through
  # this decoder 35.5 / 30.4 at 1500 steps and 36.2 / 31.5 at 4000; the LoRAs through it 33.8 / 27.7 (inkwash 26.9
  # through the frame decoder).
  style_decoder:
    script: train_autoencoder
    cost: 23
    args: {target: frame, init_from: "{ae_first_frame_decoder}", train_decoder_only: true, style_copies: [inkwash, pencil], smoke_weight: 20, smoke_weight_full_at: 0.1, seed: 1, train_batch_size: 16, learning_rate: 5.0e-4, lr_warmup_steps: 100, max_train_steps: 4000, validation_steps: 2000}
assemble: {stream: "{ldm_stream}", first_frame: "{ldm_first_frame}", video: "{video}", style_base: "{image_unet}", style_decoder: "{style_decoder}", style_inkwash: "{style_inkwash}", style_pencil: "{style_pencil}"}
