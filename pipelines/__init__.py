"""diffusers pipelines: sketch->stream function, masked sketch->first frame, video, SmokeVideoPipeline."""
