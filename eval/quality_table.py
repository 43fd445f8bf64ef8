"""One row per measured figure, with its floor, baseline and ceiling beside it; rendered as markdown and JSON.

Columns: the model's value; floor = the same architecture with random weights (or chance);
baseline = what another clip's ψ / frame / prompt gives; ceiling = an autoencoder round trip or the ground truth;
the target as text and whether the model meets it (None: no target, or not measurable).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass
class QualityRow:
    metric: str  # what is measured, with its unit
    model: float | None  # the evaluated pipeline's value (None: not measured, see note)
    floor: float | None = None
    baseline: float | None = None
    ceiling: float | None = None
    target: str = ""  # e.g. "≥ 0.65"; empty: reported without a target
    met: bool | None = None
    n: int | None = None  # how many values the mean is over (samples x seeds)
    note: str = ""  # how the floor / baseline / ceiling were obtained, caveats


def at_least(value: float | None, bound: float) -> bool | None:
    """value >= bound; None when the value is missing or NaN."""
    if value is None or math.isnan(value):
        return None
    return bool(value >= bound)


def _cell(value: float | None, digits: int) -> str:
    if value is None:
        return "—"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return f"{value:.{digits}f}"


def markdown_table(rows: list[QualityRow], digits: int = 3) -> str:
    """The table `metric | model | floor | baseline | ceiling | target | met?`, then the rows' notes as footnotes."""
    lines = ["| metric | model | floor | baseline | ceiling | target | met? |", "|---|---|---|---|---|---|---|"]
    notes: list[str] = []  # one footnote per distinct note
    for row in rows:
        label = row.metric + (f" (n={row.n})" if row.n is not None else "")
        if row.note:
            if row.note not in notes:
                notes.append(row.note)
            label += f" [{notes.index(row.note) + 1}]"
        met = {True: "yes", False: "**no**", None: "—"}[row.met]
        cells = [_cell(v, digits) for v in (row.model, row.floor, row.baseline, row.ceiling)]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {row.target or '—'} | {met} |")
    lines += [""] + [f"[{i}] {note}" for i, note in enumerate(notes, 1)] if notes else []
    return "\n".join(lines)


def rows_json(rows: list[QualityRow]) -> list[dict]:
    """The rows as JSON-able dicts (NaN becomes None)."""

    def clean(value: object) -> object:
        return None if isinstance(value, float) and math.isnan(value) else value

    return [{k: clean(v) for k, v in asdict(row).items()} for row in rows]
