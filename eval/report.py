"""Evaluation outputs: per-video CSV, summary JSON, markdown tables laid out like the dissertation's Tables 7.1 and 7.2."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from smoke_video.atomic import atomic_paths


PHYSICS_COLUMNS = (  # (summary key, markdown header)
    ("motion_cosine", "motion cos↑"),
    ("motion_residual", "motion residual↓"),
    ("transport_residual", "transport residual↓"),
    ("flicker_hf", "flicker HF↓"),
    ("flicker_total_hf", "flicker total HF↓"),
    ("motion_epe", "motion EPE (px/frame, diagnostic)"),
)


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


def per_video_csv(rows: list[dict]) -> str:
    """CSV text: one row per (method, video), the union of all metric columns (empty where not computed)."""
    columns = ["method", "video"] + sorted({k for r in rows for k in r} - {"method", "video"})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def markdown_tables(summary: dict) -> str:
    """Markdown: means (Table 7.1 layout), standard deviations (Table 7.2 layout), physics, weights used, notes."""
    labels = summary["labels"]
    methods = {m: e for m, e in summary["methods"].items() if m != "reference"}
    lines = ["# Evaluation", ""]
    counted = {m: e["frames"] for m, e in summary["methods"].items() if "frames" in e}
    if counted:
        said = [
            f"{m}: {f['min']}" if f["min"] == f["max"] else f"{m}: {f['min']}-{f['max']}" for m, f in counted.items()
        ]
        policy = summary.get("settings", {}).get("frames", "strict")
        lines += [f"Frames compared per video (--frames {policy}): " + "; ".join(said) + ".", ""]
    mean_cols = [
        (labels[m], arrow) for m, arrow in (("fvd", "↓"), ("lpips", "↓"), ("psnr", "↑"), ("ssim", "↑")) if m in labels
    ]
    if mean_cols and methods:
        lines += ["Means over videos (layout of Table 7.1).", ""]
        lines.append("| Method | " + " | ".join(f"{name}{arrow}" for name, arrow in mean_cols) + " |")
        lines.append("|---|" + "---|" * len(mean_cols))
        for method, entry in methods.items():
            cells = []
            for name, _ in mean_cols:
                stat = entry.get(name)
                if stat is None:
                    cells.append("n/a")
                elif "value" in stat:
                    ci = stat.get("ci95")
                    cells.append(_fmt(stat["value"], 2) + (f" [{_fmt(ci[0], 2)}, {_fmt(ci[1], 2)}]" if ci else ""))
                else:
                    cells.append(_fmt(stat["mean"], 2 if name.startswith("PSNR") else 4))
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
    std_cols = [labels[m] for m in ("lpips", "psnr", "ssim") if m in labels]
    if std_cols and methods:
        lines += ["Standard deviations across videos (layout of Table 7.2).", ""]
        lines.append("| Method | " + " | ".join(f"{name} std" for name in std_cols) + " |")
        lines.append("|---|" + "---|" * len(std_cols))
        for method, entry in methods.items():
            lines.append(
                f"| {method} | " + " | ".join(_fmt((entry.get(n) or {}).get("std"), 4) for n in std_cols) + " |"
            )
        lines.append("")
    phys = {m: e["physics"] for m, e in summary["methods"].items() if "physics" in e}
    if phys:
        present = [(k, h) for k, h in PHYSICS_COLUMNS if any(k in p for p in phys.values())]
        lines += ["Physics (means over videos; `reference` = the reference videos themselves).", ""]
        lines.append("| Method | " + " | ".join(h for _, h in present) + " |")
        lines.append("|---|" + "---|" * len(present))
        for method, p in phys.items():
            lines.append(
                f"| {method} | " + " | ".join(_fmt((p.get(k) or {}).get("mean"), 4) for k, _ in present) + " |"
            )
        lines.append("")
    lines += ["## Weights used", ""]
    for metric, sources in summary["weights"].items():
        lines.append(f"- {metric}: " + "; ".join(sources))
    lines += ["", "## Settings", ""]
    for key, value in summary["settings"].items():
        lines.append(f"- {key}: {value}")
    if summary.get("notes"):
        lines += ["", "## Notes", ""] + [f"- {n}" for n in summary["notes"]]
    return "\n".join(lines) + "\n"


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def write_reports(out_dir: str | Path, rows: list[dict], summary: dict) -> dict[str, Path]:
    """Write per_video.csv, summary.json and tables.md atomically into `out_dir`; returns their paths."""
    out = Path(out_dir)
    paths = {"csv": out / "per_video.csv", "json": out / "summary.json", "markdown": out / "tables.md"}
    texts = {
        "csv": per_video_csv(rows),
        "json": json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n",
        "markdown": markdown_tables(summary),
    }
    with atomic_paths(list(paths.values())) as temporaries:  # all three reports or none
        for tmp, key in zip(temporaries, paths):
            tmp.write_text(texts[key], encoding="utf-8")
    return paths
