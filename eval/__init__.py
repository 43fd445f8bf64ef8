"""Evaluation: FVD, LPIPS, PSNR, SSIM and physics metrics (`smoke_video.eval`)."""
