"""The dissertation's comparison (Tables 7.1 and 7.2) on our data: three methods, several seeds, paper figures beside.

Pure functions over `smoke-video eval` summaries (one summary per generation seed, each holding every method):
`aggregate` turns them into one number per method and metric (the mean over seeds of the per-seed value, with the
standard deviation across seeds, and for FVD each seed's bootstrap interval), and `comparison_markdown` writes the
Table 7.1 layout (means), the Table 7.2 layout (standard deviations across videos) and the physics table, each with
the dissertation's figures beside ours. Metric names are the labels eval gave them (e.g. `FVD[random-I3D]` when no
real I3D file was supplied), so a random-backbone number never appears under the real metric's name.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


METHODS = ("ours", "ours_paper", "animatediff", "vidsketch")
REQUIRED_METHODS = ("ours", "animatediff", "vidsketch")  # ours_paper: when given, or when the recipe trains it
METHOD_NAMES = {
    "ours": "Ours (shipped defaults)",
    "ours_paper": "Ours as written (OMCM, first frame repeated)",
    "animatediff": "AnimateDiff",
    "vidsketch": "VidSketch",
}
REFERENCE = "reference"

# Dissertation Table 7.1 (means) and Table 7.2 (standard deviations); their data and hardware.
PAPER_MEANS = {
    "vidsketch": {"fvd": 159.64, "lpips": 0.1286, "psnr": 19.80, "ssim": 0.8933},
    "animatediff": {"fvd": 665.90, "lpips": 0.4087, "psnr": 10.02, "ssim": 0.7303},
    "ours": {"fvd": 149.53, "lpips": 0.0887, "psnr": 18.76, "ssim": 0.8980},
}
PAPER_MEANS["ours_paper"] = PAPER_MEANS["ours"]  # the paper's "ours" is its method as written
PAPER_STDS = {
    "vidsketch": {"lpips": 0.1307, "psnr": 3.509, "ssim": 0.0727},
    "animatediff": {"lpips": 0.1206, "psnr": 2.338, "ssim": 0.0993},
    "ours": {"lpips": 0.0381, "psnr": 1.528, "ssim": 0.0569},
}
PAPER_STDS["ours_paper"] = PAPER_STDS["ours"]
MEAN_METRICS = (("fvd", "↓"), ("lpips", "↓"), ("psnr", "↑"), ("ssim", "↑"))
STD_METRICS = ("lpips", "psnr", "ssim")
# eval's physics keys (`eval.physics.video_physics`): each column has a value for every method with a ψ
PHYSICS = (
    ("motion_cosine", "motion cosine ↑"),
    ("transport_residual", "transport residual ↓"),
    ("flicker_total_hf", "flicker ↓"),
)


def _seed_stat(values: list[float]) -> dict[str, Any]:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return {"mean": None, "std_across_seeds": None, "per_seed": values}
    return {
        "mean": float(np.mean(finite)),
        "std_across_seeds": float(np.std(finite, ddof=1)) if len(finite) > 1 else None,
        "per_seed": values,
    }


def aggregate(summaries: list[dict]) -> dict[str, Any]:
    """Per method and metric, the seed-averaged value: {"labels", "methods": {m: {metric: stat}}}.

    For LPIPS/PSNR/SSIM: `mean` = mean over seeds of the per-seed mean over videos, `std_across_seeds` its
    spread, and `std_over_videos` = mean over seeds of the per-seed std over videos (Table 7.2's quantity).
    For FVD: the mean over seeds, the spread, and each seed's 95 % bootstrap interval. Physics: as LPIPS.
    """
    if not summaries:
        raise ValueError("aggregate: expected at least one eval summary, got none")
    labels = summaries[0]["labels"]
    methods: dict[str, dict[str, Any]] = {}
    names = list(summaries[0]["methods"])
    for method in names:
        entries = [s["methods"].get(method, {}) for s in summaries]
        out: dict[str, Any] = {"n_videos": [e.get("n_videos") for e in entries]}
        for metric in ("lpips", "psnr", "ssim"):
            label = labels.get(metric)
            if label is None or not any(label in e for e in entries):
                continue
            stat = _seed_stat([(e.get(label) or {}).get("mean") for e in entries])
            stds = [(e.get(label) or {}).get("std") for e in entries]
            stds = [v for v in stds if v is not None and math.isfinite(v)]
            stat["std_over_videos"] = float(np.mean(stds)) if stds else None
            out[metric] = stat
        label = labels.get("fvd")
        if label is not None and any(label in e for e in entries):
            stat = _seed_stat([(e.get(label) or {}).get("value") for e in entries])
            stat["ci95_per_seed"] = [(e.get(label) or {}).get("ci95") for e in entries]
            out["fvd"] = stat
        physics = {}
        for key, _ in PHYSICS:
            values = [((e.get("physics") or {}).get(key) or {}).get("mean") for e in entries]
            if any(v is not None for v in values):
                physics[key] = _seed_stat(values)
        if physics:
            out["physics"] = physics
        methods[method] = out
    return {"labels": labels, "methods": methods, "n_seeds": len(summaries)}


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _digits(metric: str) -> int:
    return 2 if metric in ("fvd", "psnr") else 4


def _cell(stat: dict | None, metric: str) -> str:
    if not stat or stat.get("mean") is None:
        return "n/a"
    text = _fmt(stat["mean"], _digits(metric))
    if stat.get("std_across_seeds") is not None:
        text += f" ± {_fmt(stat['std_across_seeds'], _digits(metric))}"
    return text


def comparison_markdown(agg: dict[str, Any], weights: dict[str, list[str]] | None = None) -> str:
    """tables.md: Table 7.1 and 7.2 layouts with the paper's figures beside ours, then the physics table."""
    labels = agg["labels"]
    methods = [m for m in (*METHODS, *agg["methods"]) if m in agg["methods"] and m != REFERENCE]
    methods = list(dict.fromkeys(methods))
    n_seeds = agg["n_seeds"]
    mean_cols = [(m, arrow) for m, arrow in MEAN_METRICS if labels.get(m)]
    lines = [
        "# Reproduction of Tables 7.1 and 7.2 on our data",
        "",
        f"Ours: mean over {n_seeds} generation seed(s) of the mean over test videos, ± the standard deviation across "
        "seeds; FVD per seed comes with a 95 % bootstrap interval in summary.json. Paper: the dissertation's figures "
        "(their data, resolution and weights), shown for the shape of the comparison, not as comparable numbers.",
        "",
        "## Table 7.1 layout (means)",
        "",
        "| Method | " + " | ".join(f"{labels[m]}{a} (ours) | {m.upper()}{a} (paper)" for m, a in mean_cols) + " |",
        "|---|" + "---|---|" * len(mean_cols),
    ]
    for method in methods:
        entry = agg["methods"][method]
        paper = PAPER_MEANS.get(method, {})
        cells = [f"{_cell(entry.get(m), m)} | {_fmt(paper.get(m), _digits(m))}" for m, _ in mean_cols]
        lines.append(f"| {METHOD_NAMES.get(method, method)} | " + " | ".join(cells) + " |")
    std_cols = [m for m in STD_METRICS if labels.get(m)]
    lines += [
        "",
        "## Table 7.2 layout (standard deviations across test videos, mean over seeds)",
        "",
        "| Method | " + " | ".join(f"{labels[m]} std (ours) | {m.upper()} std (paper)" for m in std_cols) + " |",
        "|---|" + "---|---|" * len(std_cols),
    ]
    for method in methods:
        entry = agg["methods"][method]
        paper = PAPER_STDS.get(method, {})
        cells = [
            f"{_fmt((entry.get(m) or {}).get('std_over_videos'), _digits(m))} | {_fmt(paper.get(m), _digits(m))}"
            for m in std_cols
        ]
        lines.append(f"| {METHOD_NAMES.get(method, method)} | " + " | ".join(cells) + " |")
    phys_methods = [m for m in (*methods, REFERENCE) if "physics" in agg["methods"].get(m, {})]
    if phys_methods:
        lines += [
            "",
            "## Physics (beyond the paper; `ground truth` = the test clips themselves)",
            "",
            "| Method | " + " | ".join(h for _, h in PHYSICS) + " |",
            "|---|" + "---|" * len(PHYSICS),
        ]
        for method in phys_methods:
            p = agg["methods"][method]["physics"]
            name = "ground truth" if method == REFERENCE else METHOD_NAMES.get(method, method)
            lines.append(f"| {name} | " + " | ".join(_cell(p.get(k), "physics") for k, _ in PHYSICS) + " |")
    if weights:
        lines += ["", "## Weights each metric used", ""] + [f"- {k}: {'; '.join(v)}" for k, v in weights.items()]
    return "\n".join(lines) + "\n"


def shape_check(agg: dict[str, Any]) -> list[str]:
    """Plain sentences: where ours (and ours as written) is / is not ahead of AnimateDiff (the paper's claim),
    metric by metric."""
    base = agg["methods"].get("animatediff")
    out = []
    for method, word in (("ours", "ours"), ("ours_paper", "ours as written")):
        ours = agg["methods"].get(method)
        if not ours or not base:
            continue
        for metric, arrow in (*MEAN_METRICS, ("motion_cosine", "↑")):
            a = (ours.get("physics", {}) if metric == "motion_cosine" else ours).get(metric, {}).get("mean")
            b = (base.get("physics", {}) if metric == "motion_cosine" else base).get(metric, {}).get("mean")
            if a is None or b is None:
                continue
            ahead = a < b if arrow == "↓" else a > b
            out.append(f"{metric}: {word} {a:.4g} vs AnimateDiff {b:.4g} -> {'ahead' if ahead else 'NOT ahead'}")
    return out
