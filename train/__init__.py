"""accelerate training scripts, one per model (`smoke_video.train`), and the small modules they share.

Shared: `args` (argument groups, `--config`, the saved config), `runtime` (accelerator, data loader, optimizer,
LR schedule), `checkpointing` (save_state hooks writing save_pretrained folders, atomic checkpoint-N/ and final/,
resume), `objectives` (losses, targets, timestep samplers), `validation` (JSONL logs, images, trackers) and
`metrics` (ψ Pearson, velocity cosine, PSNR). The interface: docs/training.md.
"""
