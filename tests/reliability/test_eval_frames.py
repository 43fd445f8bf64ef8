"""Evaluation says what it compared: frames per video in every output file, `--frames truncate` refuses
under half the frames unless asked, a missing split named as such, hints only where the command has the flags."""

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest


def _video(path: Path, frames: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    np.savez(path, video=rng.integers(0, 256, (frames, 32, 32, 3), dtype=np.uint8))


def _sets(tmp: Path, pred_frames: list[int], ref_frames: int = 12) -> tuple[Path, Path]:
    pred, ref = tmp / "pred", tmp / "ref"
    pred.mkdir()
    ref.mkdir()
    for i, frames in enumerate(pred_frames):
        _video(pred / f"v{i}.npz", frames, seed=i)
        _video(ref / f"v{i}.npz", ref_frames, seed=100 + i)
    return pred, ref


EVAL = ["eval", "--metrics=psnr,ssim", "--no-progress"]

# (id, frames of each prediction (references: 12), extra flags, exit code, frames reported per video or error texts)
CASES = [
    ("same-length", [12, 12], [], 0, [12, 12]),
    ("truncate-8-of-12", [8, 12], ["--frames=truncate"], 0, [8, 12]),
    ("truncate-1-of-12-refused", [1, 12], ["--frames=truncate"], 2, ["v0", "1 of 12 frames", "--allow-few-frames"]),
    ("truncate-1-of-12-allowed", [1, 12], ["--frames=truncate", "--allow-few-frames"], 0, [1, 12]),
    ("strict-mismatch-hint", [8, 12], [], 2, ["8 frames vs 12", "--frames truncate"]),
    ("no-hints-for-other-commands", [8, 12], ["--no-hints"], 2, ["8 frames vs 12"]),
]


@pytest.mark.parametrize("pred_frames, flags, code, expected", [pytest.param(*c[1:], id=c[0]) for c in CASES])
def test_eval_reports_the_frames_it_compared(pred_frames, flags, code, expected, tmp_path, run_cli):
    pred, ref = _sets(tmp_path, pred_frames)
    out = tmp_path / "out"
    got, err = run_cli([*EVAL, f"--pred=ours={pred}", f"--ref={ref}", f"--out={out}", *flags])
    assert got == code, err
    if code:
        for text in expected:
            assert text in err, f"{text!r} not in {err!r}"
        if "--no-hints" in flags:
            assert "--frames truncate" not in err and "--resize" not in err
        assert not out.exists() or not any(out.iterdir())
        return
    rows = list(csv.DictReader((out / "per_video.csv").open()))
    assert [int(r["frames"]) for r in rows] == expected
    summary = json.loads((out / "summary.json").read_text())
    assert summary["methods"]["ours"]["frames"]["per_video"] == {"v0": expected[0], "v1": expected[1]}
    low, high = min(expected), max(expected)
    said = f"ours: {low}" + ("" if low == high else f"-{high}")
    assert said in (out / "tables.md").read_text()


def test_a_missing_split_is_named(dataset, tmp_path, run_cli):
    root = tmp_path / "data"
    shutil.copytree(dataset, root)
    manifest = root / "manifest.jsonl"
    lines = [line for line in manifest.read_text().splitlines() if json.loads(line)["split"] != "test"]
    manifest.write_text("\n".join(lines) + "\n")
    code, err = run_cli([*EVAL, f"--pred=ours={root}", f"--ref={root}", "--split=test", f"--out={tmp_path / 'o'}"])
    assert code == 2 and "'test' split" in err and "no videos found" not in err, err
