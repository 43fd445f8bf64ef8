"""Where a saved pipeline's weights came from: a small JSON record beside `model_index.json`.

The record is `smoke_video_provenance.json` in the folder `save_pretrained` writes:

    {"format": 1, "source": "random-preset" | "training-run" | "user-folder", "details": {...}}

- "random-preset": random weights from a preset or config (`from_config`); details: `preset`, `seed`,
  and `pretrained` (stage -> folder) for stages loaded instead of built.
- "training-run": weights written by a training script; details: what the script records (e.g. `script`,
  `step`, `dataset`, `output_dir`).
- "user-folder": weights loaded from a folder the user supplied (e.g. SD1.5 via `from_sd15`, or a saved
  folder that carries no record); details: `path`.

`write` (atomic) and `read` are the whole interface; pipelines set `pipe.provenance` and their
`save_pretrained` / `from_pretrained` call these (`pipelines/pipeline_folder.py`). A training script
saves its pipeline and then calls `write(folder, "training-run", script=..., step=...)`.

Records that leave the machine name folders relative to a root (`relative_paths`: the run folder of a
recipe), never the absolute folders of the machine that wrote them; `absolute_paths_in` finds any left.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from smoke_video.atomic import atomic_write_text


FILE = "smoke_video_provenance.json"
SOURCES = ("random-preset", "training-run", "user-folder")
FORMAT = 1


@dataclass(frozen=True)
class Provenance:
    source: str  # one of SOURCES
    details: dict[str, Any] = field(default_factory=dict)  # JSON-able facts about the source

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(f"provenance source: expected one of {SOURCES}, got {self.source!r}")
        try:
            json.dumps(self.details)
        except (TypeError, ValueError) as err:
            raise ValueError(f"provenance details: expected JSON-able values, got {err}") from None

    @property
    def is_random(self) -> bool:
        """True for random weights (a preset), which show the mechanics and not smoke."""
        return self.source == "random-preset"

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "source": self.source, "details": dict(self.details)}

    def describe(self) -> str:
        """One line for messages, e.g. "random-preset (preset 'tiny', seed 0)"."""
        parts = ", ".join(f"{k} {v!r}" for k, v in sorted(self.details.items()))
        return f"{self.source} ({parts})" if parts else self.source


def write(folder: str | os.PathLike, source: str | Provenance, **details: Any) -> Provenance:
    """Record (atomically) where the weights in `folder` came from; returns the record."""
    record = source if isinstance(source, Provenance) else Provenance(source, details)
    if isinstance(source, Provenance) and details:
        record = Provenance(source.source, {**source.details, **details})
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"provenance folder: expected an existing directory, got {str(folder)!r}")
    atomic_write_text(folder / FILE, json.dumps(record.to_dict(), indent=1, sort_keys=True) + "\n")
    return record


def read(folder: str | os.PathLike) -> Provenance | None:
    """The folder's record, or None when it has none; a malformed record is a ValueError naming the file."""
    path = Path(folder) / FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: expected a provenance record (JSON), got unreadable content ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("details", {}), dict):
        raise ValueError(f"{path}: expected {{'source': ..., 'details': {{...}}}}, got {type(data).__name__}")
    try:
        return Provenance(data.get("source"), data.get("details", {}))
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def of_folder(folder: str | os.PathLike) -> Provenance:
    """`read(folder)`, or "user-folder" with the path when the folder carries no record."""
    return read(folder) or Provenance("user-folder", {"path": os.fspath(folder)})


def relative_paths(value: Any, root: str | os.PathLike) -> Any:
    """JSON data with every absolute path string rewritten relative to `root` (POSIX separators)."""
    if isinstance(value, dict):
        return {key: relative_paths(item, root) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [relative_paths(item, root) for item in value]
    if isinstance(value, str) and os.path.isabs(value):
        return Path(os.path.relpath(value, os.path.abspath(root))).as_posix()
    return value


def absolute_paths_in(folder: str | os.PathLike) -> list[str]:
    """`"file: path"` for every absolute path string in the JSON files under `folder` (empty when clean)."""
    found = []
    for path in sorted(Path(folder).rglob("*.json")):
        stack = [json.loads(path.read_text(encoding="utf-8"))]
        while stack:
            value = stack.pop()
            if isinstance(value, dict):
                stack.extend(value.values())
            elif isinstance(value, list):
                stack.extend(value)
            elif isinstance(value, str) and os.path.isabs(value):
                found.append(f"{path.relative_to(folder)}: {value}")
    return found


def combine(stages: dict[str, Provenance | None]) -> Provenance:
    """One record for a pipeline composed of stages: random if any stage is, a training run if all are, else a
    user folder (None = not known, counted as a user folder); the stage records are kept in `details["stages"]`."""
    sources = {name: record.source if record is not None else "user-folder" for name, record in stages.items()}
    if any(source == "random-preset" for source in sources.values()):
        source = "random-preset"
    elif sources and all(source == "training-run" for source in sources.values()):
        source = "training-run"
    else:
        source = "user-folder"
    details = {
        name: record.to_dict() if record is not None else {"source": "unknown"} for name, record in stages.items()
    }
    return Provenance(source, {"stages": details})
