"""Loading the trained pipeline shipped inside the package (`smoke_video/pretrained/<name>/`, see its model card)."""

from __future__ import annotations

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pretrained import DEFAULT, pipeline_path


def load_pipeline(name: str = DEFAULT, **kwargs) -> SmokeVideoPipeline:
    """`SmokeVideoPipeline.from_pretrained` on a shipped pipeline (keyword arguments are passed on)."""
    return SmokeVideoPipeline.from_pretrained(pipeline_path(name), **kwargs)
