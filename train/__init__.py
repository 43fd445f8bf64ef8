"""accelerate training scripts, one per model (`smoke_video.train`)."""
