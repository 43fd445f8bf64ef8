"""The trained pipeline shipped inside the package: `smoke-video generate`'s and the studio's default model.

The folder `smoke_video/pretrained/<name>/` is a `SmokeVideoPipeline.save_pretrained` folder made by
`smoke-video train --recipe cpu`; its `README.md` is the model card (data, recipe, wall time, machine, metrics,
license) and `smoke_video_provenance.json` records it as a training run.

    from smoke_video.pipelines.pretrained import load_pipeline
    pipe = load_pipeline()  # = SmokeVideoPipeline.from_pretrained(pipeline_path())
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


DEFAULT = "smoke-cpu"  # the model `generate`, the studio and `load_pipeline()` use


def available() -> list[str]:
    """Names of the pipelines shipped in the package."""
    root = resources.files(__name__)
    return sorted(p.name for p in root.iterdir() if p.is_dir() and p.joinpath("model_index.json").is_file())


def pipeline_path(name: str = DEFAULT) -> Path:
    """The folder of a shipped pipeline; a clear error when this installation has none of that name."""
    folder = Path(str(resources.files(__name__).joinpath(name)))
    if not (folder / "model_index.json").is_file():
        raise FileNotFoundError(
            f"shipped pipeline: expected {name!r} among the package's pipelines {available()}, got no folder at {folder}"
        )
    return folder


def default_pipeline_path() -> Path:
    """The folder of the default shipped pipeline (`DEFAULT`): what `generate` and the studio use."""
    return pipeline_path(DEFAULT)
