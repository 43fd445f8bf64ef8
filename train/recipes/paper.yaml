name: paper
description: >
  Dissertation Sec. 7.1-7.2 on GPUs: the `paper` dataset (384x384, 580 scenes, 17-frame samples at 8 fps), Stable
  Diffusion 1.5 as the frozen base image model and AnimateDiff's motion modules, both from local folders
  (nothing is downloaded). The autoencoders for psi and sketches and the two sketch LDMs train from scratch at SD
  size; the image U-Net is not trained (SD1.5 is given); the video stage fine-tunes the motion modules and the
  first-frame channels; the OMCM then trains alone with the base frozen, MotionCtrl's recipe (t in [700, 1000)
  with p = 0.8), 50 epochs. Launch with accelerate on one or many GPUs (`accelerate config` first).
dataset: {preset: paper}
model_preset: sd15
inputs:
  sd15: Stable Diffusion 1.5 folder in diffusers layout (unet/, vae/, text_encoder/, tokenizer/, scheduler/)
  animatediff: AnimateDiff motion adapter folder (MotionAdapter.save_pretrained layout)
launcher: [accelerate, launch, --mixed_precision, fp16, -m]
common: {threads: 8, seed: 0, mixed_precision: fp16, checkpointing_steps: 2000, checkpoints_total_limit: 3, dataloader_num_workers: 4}
stages:
  ae_psi:
    script: train_autoencoder
    cost: 60
    args: {target: psi, train_batch_size: 8, learning_rate: 1.0e-4, max_train_steps: 40000, validation_steps: 5000}
  ae_sketch:
    script: train_autoencoder
    cost: 60
    args: {target: sketch, train_batch_size: 8, learning_rate: 1.0e-4, max_train_steps: 40000, validation_steps: 5000}
  ae_masked_sketch:
    script: train_autoencoder
    cost: 60
    args: {target: masked_sketch, train_batch_size: 8, learning_rate: 1.0e-4, max_train_steps: 40000, validation_steps: 5000}
  ldm_stream:
    script: train_stream_ldm
    cost: 240
    args: {vae: "{ae_psi}", cond_vae: "{ae_sketch}", train_batch_size: 16, learning_rate: 1.0e-4, max_train_steps: 100000, validation_steps: 5000}
  ldm_first_frame:
    script: train_first_frame_ldm
    cost: 240
    args: {vae: "{sd15}/vae", cond_vae: "{ae_masked_sketch}", train_batch_size: 16, learning_rate: 1.0e-4, max_train_steps: 100000, validation_steps: 5000}
  video:
    script: train_video
    cost: 600
    args: {image_unet: "{sd15}", motion_adapter: "{animatediff}", train_unet: motion_and_conv_in, train_batch_size: 1, gradient_accumulation_steps: 4, learning_rate: 1.0e-4, max_train_steps: 20000, validation_steps: 2000}
  motion_control:
    script: train_motion_control
    cost: 900
    args: {video_pipeline: "{video}", condition: psi_image, trainable: omcm, train_batch_size: 1, gradient_accumulation_steps: 4, learning_rate: 1.0e-4, num_train_epochs: 50, validation_steps: 2000}
assemble: {stream: "{ldm_stream}", first_frame: "{ldm_first_frame}", video: "{motion_control}"}
