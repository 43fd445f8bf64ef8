name: cpu
description: >
  The whole stack on a 2-core CPU from our own simulated data (the `cpu` dataset preset, 64x64), at the `cpu`
  model preset. Two chains run side by side, one single-threaded process per core: autoencoders -> sketch LDMs,
  and frame autoencoder -> base image U-Net -> video U-Net -> OMCM. Step counts are set from measured speeds so
  that the recipe ends within 2.5 h wall on 2 cores (the runner's schedule replayed with the stage walls: 1.9 h on
  the development VM, 3.2 h on a 1.7x slower VM; benchmarks/bench_recipe_schedule.py, BENCHMARKS.md).
dataset: {preset: cpu}
model_preset: cpu
common: {threads: 1, seed: 0, checkpointing_steps: 500, checkpoints_total_limit: 1}
stages:
  # The frame autoencoders weigh each pixel's error by its distance from the background (`smoke_weight`): smoke
  # covers a few % of a frame, and with plain MSE its colour was what the round trip lost (BENCHMARKS.md).
  # `ae_frame` is the video's (8x downsampling); `ae_first_frame` the first-frame LDM's, on a finer latent (4x):
  # the 8x round trip loses the colour of the thin first-frame smoke on about half of the frames.
  # The first-frame stage also trains on recoloured copies of its frames (`recolour_copies`, sim/recolour.py: the
  # same smoke in other named colours over other backgrounds, the renderer's exact blend, prompts rewritten): the
  # 160 train scenes show 49 colour x background pairs, and pairs they never show (red smoke on black) came back in
  # a neighbouring colour (red -> orange) from the autoencoder and the LDM alike.
  ae_frame:
    script: train_autoencoder
    cost: 6
    args: {target: video_frame, smoke_weight: 20, train_batch_size: 16, learning_rate: 2.0e-3, lr_warmup_steps: 100, max_train_steps: 2500, validation_steps: 1250}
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
  image_unet:
    script: train_image_unet
    cost: 8
    args: {vae: "{ae_frame}", prediction_type: v_prediction, prompt_dropout: 0.1, train_batch_size: 32, learning_rate: 1.0e-3, lr_warmup_steps: 200, max_train_steps: 4000, validation_steps: 2000}
  # The video U-Net trains with PYoCo's mixed noise prior (frames of the noise correlate by 0.9: coherent frames
  # instead of flicker) and the ψ-advected first-frame guide (its first-frame channels hold the first frame carried
  # along ψ's flow, `psi_advection`); the OMCM stage below inherits both from its config.
  video:
    script: train_video
    cost: 15
    args: {image_unet: "{image_unet}", train_unet: all, prediction_type: v_prediction, noise_correlation: 0.9, first_frame_guide: advected, prompt_dropout: 0.1, train_batch_size: 4, learning_rate: 3.0e-4, lr_warmup_steps: 100, max_train_steps: 1800, validation_steps: 900, checkpointing_steps: 300}
  motion_control:
    script: train_motion_control
    cost: 22
    args: {video_pipeline: "{video}", condition: psi_image, trainable: all, adapter_lr_multiplier: 10, motion_control_mid_block: true, train_batch_size: 4, learning_rate: 3.0e-4, lr_warmup_steps: 100, max_train_steps: 2000, validation_steps: 1000, checkpointing_steps: 300, gain_windows: 48, gain_seeds: [0, 1, 2, 3]}
  # More training of the whole video model with its OMCM (continued from `motion_control`, a fresh schedule, half of
  # the timesteps below 700): after 1800 + 2000 steps the videos still flicker (mean frame change 1.9/255 against
  # 0.4/255 for true clips), which hides the motion ψ gives them. Two threads: it runs alone at the end.
  # Sampled with frames of the noise correlated by 0.995 (`sampling_noise_correlation`, recorded in the U-Net's
  # config; training keeps 0.9): the shipped model flickers least and follows ψ best so (flow cosine 0.19 / 0.24 /
  # 0.33 / 0.43 at 0.9 / 0.95 / 0.98 / 0.995 on 10 test clips; the benchmark: BENCHMARKS.md "Trained model").
  motion_control_more:
    script: train_motion_control
    cost: 25
    args: {video_pipeline: "{motion_control}", condition: psi_image, omcm_init: pipeline, trainable: all, adapter_lr_multiplier: 3, high_timestep_probability: 0.5, sampling_noise_correlation: 0.995, threads: 2, train_batch_size: 4, learning_rate: 2.0e-4, lr_warmup_steps: 50, max_train_steps: 2500, validation_steps: 100000, checkpointing_steps: 500, gain_windows: 48, gain_seeds: [0, 1, 2, 3]}
  # The VidSketch-style baseline of Table 7.1: the raw streamline sketch through the same adapter, same recipe and
  # budget (steps x batch) as `motion_control`; not part of the shipped pipeline (`smoke-video reproduce` uses it).
  # VidSketch has no ψ, so its first-frame channels go back to the static first frame.
  motion_control_sketch:
    script: train_motion_control
    cost: 22
    args: {video_pipeline: "{video}", condition: sketch, first_frame_guide: static, trainable: all, adapter_lr_multiplier: 10, motion_control_mid_block: true, train_batch_size: 4, learning_rate: 3.0e-4, lr_warmup_steps: 100, max_train_steps: 2000, validation_steps: 1000, checkpointing_steps: 300, gain_windows: 48, gain_seeds: [0, 1, 2, 3]}
assemble: {stream: "{ldm_stream}", first_frame: "{ldm_first_frame}", video: "{motion_control_more}"}
