"""Example sketches with their prompts, shipped with the package (`make demo`, `smoke-video generate --example`)."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path


_ROOT = resources.files(__name__)
EXAMPLES: dict[str, dict[str, str]] = json.loads(_ROOT.joinpath("examples.json").read_text(encoding="utf-8"))


def sketch_path(name: str) -> Path:
    """The example's sketch image file; a clear error for an unknown name."""
    if name not in EXAMPLES:
        raise KeyError(f"example: expected one of {sorted(EXAMPLES)}, got {name!r}")
    return Path(str(_ROOT.joinpath(EXAMPLES[name]["sketch"])))
