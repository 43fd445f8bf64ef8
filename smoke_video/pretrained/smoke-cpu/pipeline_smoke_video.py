"""Written by smoke_video's save_pretrained so that DiffusionPipeline.from_pretrained finds SmokeVideoPipeline."""

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline  # noqa: F401
