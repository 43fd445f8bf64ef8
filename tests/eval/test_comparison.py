"""The Table 7.1 / 7.2 writer: seed aggregation, the paper's figures beside ours, labels kept, the shape check."""

import math

import numpy as np
import pytest

from smoke_video.eval.comparison import (
    PAPER_MEANS,
    PAPER_STDS,
    PHYSICS,
    aggregate,
    comparison_markdown,
    shape_check,
)
from smoke_video.eval.physics import video_physics


def _summary(shift: float) -> dict:
    labels = {"fvd": "FVD[random-I3D]", "lpips": "LPIPS[random-AlexNet+lin]", "psnr": "PSNR", "ssim": "SSIM"}

    def method(psnr: float, fvd: float, cosine: float) -> dict:
        return {
            "n_videos": 20,
            "PSNR": {"mean": psnr + shift, "std": 1.5, "n": 20},
            "SSIM": {"mean": 0.8, "std": 0.05, "n": 20},
            "LPIPS[random-AlexNet+lin]": {"mean": 0.2, "std": 0.04, "n": 20},
            "FVD[random-I3D]": {"value": fvd + shift, "ci95": [fvd - 5, fvd + 5]},
            "physics": {
                "motion_cosine": {"mean": cosine},
                "transport_residual": {"mean": 0.5},
                "flicker_total_hf": {"mean": 0.01},
            },
        }

    return {
        "labels": labels,
        "methods": {
            "ours": method(20.0, 100.0, 0.4),
            "animatediff": method(15.0, 300.0, 0.1),
            "vidsketch": method(19.0, 120.0, 0.3),
            "reference": {"n_videos": 20, "physics": {"motion_cosine": {"mean": 0.6}}},
        },
        "weights": {"PSNR": ["none (no network)"]},
    }


def test_aggregate_means_over_seeds_and_spread():
    agg = aggregate([_summary(0.0), _summary(1.0)])
    psnr = agg["methods"]["ours"]["psnr"]
    assert psnr["mean"] == pytest.approx(20.5)
    assert psnr["std_across_seeds"] == pytest.approx(math.sqrt(0.5))
    assert psnr["std_over_videos"] == pytest.approx(1.5)
    assert agg["methods"]["ours"]["fvd"]["mean"] == pytest.approx(100.5)
    assert agg["methods"]["ours"]["fvd"]["ci95_per_seed"] == [[95, 105], [95, 105]]
    assert agg["methods"]["reference"]["physics"]["motion_cosine"]["mean"] == pytest.approx(0.6)
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])


def test_tables_put_the_paper_beside_ours_and_keep_random_labels():
    md = comparison_markdown(aggregate([_summary(0.0)]), {"PSNR": ["none (no network)"]})
    rows = {line.split("|")[1].strip(): line for line in md.splitlines() if line.startswith("| ")}
    assert "FVD[random-I3D]↓ (ours)" in md and "| FVD↓ (paper)" in md  # the random label, never the real name
    assert "| FVD[random-I3D]" not in md.replace("FVD[random-I3D]↓ (ours)", "")
    ours_means = [line for line in md.splitlines() if line.startswith("| Ours (shipped defaults) |")]
    assert f"{PAPER_MEANS['ours']['fvd']:.2f}" in ours_means[0] and "100.00" in ours_means[0]
    assert (
        f"{PAPER_STDS['animatediff']['psnr']:.2f}"
        in [x for x in md.splitlines() if x.startswith("| AnimateDiff |")][1]
    )
    assert "ground truth" in rows and "0.6000" in rows["ground truth"]
    assert "Weights each metric used" in md


def test_shape_check_says_where_ours_is_not_ahead():
    agg = aggregate([_summary(0.0)])
    lines = shape_check(agg)
    assert any(line.startswith("psnr:") and "-> ahead" in line for line in lines)
    agg["methods"]["ours"]["psnr"]["mean"] = 1.0
    assert any(line.startswith("psnr:") and "NOT ahead" in line for line in shape_check(agg))


def test_every_physics_column_is_a_key_that_eval_computes():
    rng = np.random.default_rng(0)
    video = rng.random((6, 32, 32, 3)).astype(np.float32)
    computed = video_physics(video, rng.normal(size=(1, 32, 32)).astype(np.float32))
    assert {key for key, _ in PHYSICS} <= set(computed)  # no column that can only print n/a
    md = comparison_markdown(aggregate([_summary(0.0)]))
    rows = [line for line in md.splitlines() if line.startswith("| Ours (shipped defaults) |")]
    ours = rows[-1]  # the physics table's row
    assert "n/a" not in ours and "0.5000" in ours and "0.0100" in ours
