"""2D incompressible smoke simulator, derived fields and dataset builder (`smoke_video.sim`)."""
