"""`smoke-video eval` end to end on tiny synthetic videos: outputs, labels, cache, mismatch and missing-weights errors."""

import csv
import json
import re
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch

from smoke_video.cli.main import main
from smoke_video.eval.evaluate import Backbones, metric_labels
from smoke_video.eval.i3d import I3DFeatureExtractor, InceptionI3d
from smoke_video.eval.lpips import ALEXNET_CHANNELS, AlexNetFeatures, LPIPSAlex
from smoke_video.eval.weights import I3D_SPEC, LPIPS_SPEC, WeightsSource


NAMES = ("v0", "v1", "v2")
FRAMES, SIZE = 16, 32


def _video(rng: np.random.Generator, frames: int = FRAMES, size: int = SIZE) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    cy, cx = rng.uniform(0.3 * size, 0.7 * size, 2)
    out = []
    for t in range(frames):
        blob = np.exp(-((yy - cy + 0.5 * t) ** 2 + (xx - cx) ** 2) / (2 * (0.2 * size) ** 2))
        out.append(blob * (0.8 + 0.2 * np.sin(xx / 3.0 + t)))
    return np.repeat((np.clip(np.stack(out), 0, 1) * 255).astype(np.uint8)[..., None], 3, axis=-1)  # (F, H, W, 3)


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))  # an empty hub cache: no weights anywhere
    for env in ("SMOKE_VIDEO_I3D_WEIGHTS", "SMOKE_VIDEO_LPIPS_WEIGHTS", "SMOKE_VIDEO_ALEXNET_WEIGHTS"):
        monkeypatch.delenv(env, raising=False)
    rng = np.random.default_rng(0)
    d = {k: tmp_path / k for k in ("ref", "ours", "animatediff", "psi")}
    for p in d.values():
        p.mkdir()
    for i, name in enumerate(NAMES):
        ref = _video(rng)
        np.savez(d["ref"] / f"{name}.npz", video=ref)
        noisy = np.clip(ref.astype(int) + rng.integers(-12, 13, ref.shape), 0, 255).astype(np.uint8)
        if i == 0:
            iio.imwrite(d["ours"] / f"{name}.gif", noisy)
        elif i == 1:
            (d["ours"] / name).mkdir()
            for t, frame in enumerate(noisy):
                iio.imwrite(d["ours"] / name / f"{t:03d}.png", frame)
        else:
            np.savez(d["ours"] / f"{name}.npz", video=noisy)
        np.savez(d["animatediff"] / f"{name}.npz", video=_video(rng))
        np.save(d["psi"] / f"{name}.npy", rng.standard_normal((24, 24)).astype(np.float32))
    d["out"] = tmp_path / "out"
    return d


def _args(d, *extra, preds=("ours", "animatediff")):
    args = ["eval", "--ref", str(d["ref"]), "--out", str(d["out"]), "--no-progress"]
    for p in preds:
        args += ["--pred", f"{p}={d[p]}"]
    return args + list(extra)


RANDOM = ("--allow-random-backbones", "--fvd-resolution", "32", "--fvd-bootstrap", "5")
METRIC_NAME = re.compile(r"\b(FVD|LPIPS)\b(\[[^\]]*\])?")


def _names_labelling_values(out_dir, captured) -> list[str]:
    """Every FVD/LPIPS name that labels a value in any output: CSV columns, JSON keys, markdown table
    cells and `name:` prefixes of bullets, stdout and stderr lines."""
    places = open(out_dir / "per_video.csv").readline().strip().split(",")

    def keys(obj):
        if isinstance(obj, dict):
            for k, v in obj.items():
                yield k
                yield from keys(v)
        elif isinstance(obj, list):
            for v in obj:
                yield from keys(v)

    summary = json.loads((out_dir / "summary.json").read_text())
    places += list(keys(summary)) + list(summary["labels"].values())
    for line in (out_dir / "tables.md").read_text().splitlines():
        places += line.split("|") if line.startswith("|") else [line.partition(":")[0]]
    places += [line.partition(":")[0] for line in (captured.out + captured.err).splitlines()]
    return [m.group(0) for p in places for m in METRIC_NAME.finditer(p)]


def test_end_to_end_with_labelled_random_backbones(dirs, capsys):
    assert main(_args(dirs, "--psi", str(dirs["psi"]), *RANDOM)) == 0
    summary = json.loads((dirs["out"] / "summary.json").read_text())
    fvd, lp = "FVD[random-I3D,32px]", "LPIPS[random-AlexNet+lin]"
    assert summary["labels"] == {"psnr": "PSNR", "ssim": "SSIM", "fvd": fvd, "lpips": lp}
    ours = summary["methods"]["ours"]
    assert {"FVD", "LPIPS"}.isdisjoint(ours) and fvd in ours and lp in ours
    assert ours["PSNR"]["n"] == 3 and ours["PSNR"]["std"] > 0 and ours[fvd]["n_bootstrap"] == 5
    assert (
        ours["PSNR"]["mean"] > summary["methods"]["animatediff"]["PSNR"]["mean"] + 5
    )  # noisy copy beats unrelated videos
    assert "motion_cosine" in summary["methods"]["reference"]["physics"]
    assert "random-init" in summary["weights"][fvd][0]
    with open(dirs["out"] / "per_video.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 and {r["method"] for r in rows} == {"ours", "animatediff", "reference"}
    assert lp in rows[0] and "LPIPS" not in rows[0] and "motion_cosine" in rows[0]
    md = (dirs["out"] / "tables.md").read_text()
    assert f"| Method | {fvd}↓ | {lp}↓ | PSNR↑ | SSIM↑ |" in md
    assert f"| Method | {lp} std | PSNR std | SSIM std |" in md
    assert "| ours |" in md and "| animatediff |" in md and "| FVD↓" not in md
    for block in md.split("\n\n"):  # every markdown table is rectangular
        table = [line for line in block.splitlines() if line.startswith("|")]
        assert len({line.count("|") for line in table}) <= 1, block
    captured = capsys.readouterr()
    assert "random-init" in captured.err
    names = _names_labelling_values(dirs["out"], captured)
    assert fvd in names and lp in names and all("[random-" in n for n in names), names  # never the bare names
    psnr = [float(r["PSNR"]) for r in rows if r["method"] == "ours"]
    assert ours["PSNR"]["std"] == pytest.approx(np.std(psnr, ddof=1), abs=1e-3)  # sample std (CSV has 6 digits)
    assert ours["PSNR"]["mean"] == pytest.approx(np.mean(psnr), abs=1e-3)

    # a rerun with a new method reuses the cached reference features; identical videos give the identities
    assert main(_args(dirs, *RANDOM, "--metrics", "fvd,lpips,psnr,ssim", "--pred", f"copy={dirs['ref']}")) == 0
    summary = json.loads((dirs["out"] / "summary.json").read_text())
    # keys are content hashes: `copy` holds the reference files, so all 12 feature look-ups hit the cache
    assert summary["feature_cache"] == {**summary["feature_cache"], "hits": 12, "misses": 0}
    copy = summary["methods"]["copy"]
    assert copy["PSNR"]["mean"] == 100.0 and copy["SSIM"]["mean"] == pytest.approx(1.0, abs=1e-6)
    assert copy[lp]["mean"] == 0.0 and copy[fvd]["value"] == pytest.approx(0.0, abs=1e-6)


def test_name_mismatch_is_one_error(dirs, capsys):
    (dirs["ours"] / "v2.npz").unlink()
    np.savez(dirs["ours"] / "extra.npz", video=_video(np.random.default_rng(1)))
    (dirs["animatediff"] / "v0.npz").unlink()
    (dirs["psi"] / "v1.npy").unlink()
    assert main(_args(dirs, "--metrics", "psnr", "--psi", str(dirs["psi"]))) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "--pred ours: expected every --ref name, got 1 missing video(s) present in --ref: v2" in err
    assert "1 video(s) not in --ref: extra" in err
    assert "--pred animatediff: expected every --ref name, got 1 missing video(s) present in --ref: v0" in err
    assert f"--psi {dirs['psi']}: expected a psi for every --ref name, got none (.npy/.npz) for: v1" in err
    assert not (dirs["out"] / "summary.json").exists()


def test_shape_mismatch_is_one_error_unless_a_policy_allows_it(dirs, capsys):
    rng = np.random.default_rng(2)
    np.savez(dirs["ours"] / "v2.npz", video=_video(rng, frames=FRAMES + 2))
    np.savez(dirs["animatediff"] / "v1.npz", video=_video(rng, size=64))
    assert main(_args(dirs, "--metrics", "psnr,ssim")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "2 problem(s) with the video shapes" in err
    assert "ours/v2: 18 frames vs 16 in --ref" in err and "animatediff/v1: 64x64 px vs 32x32 in --ref" in err
    assert main(_args(dirs, "--metrics", "psnr,ssim", "--frames", "truncate", "--resize", "ref")) == 0
    summary = json.loads((dirs["out"] / "summary.json").read_text())
    assert summary["methods"]["animatediff"]["PSNR"]["n"] == 3
    # truncation also cuts a per-frame psi (16 frames) to a shorter prediction (14 frames)
    np.savez(dirs["ours"] / "v2.npz", video=_video(rng, frames=FRAMES - 2))
    np.save(dirs["psi"] / "v2.npy", rng.standard_normal((FRAMES, 24, 24)).astype(np.float32))
    policies = ("--frames", "truncate", "--resize", "ref", "--psi", str(dirs["psi"]))
    assert main(_args(dirs, "--metrics", "physics", *policies)) == 0
    with open(dirs["out"] / "per_video.csv") as fh:
        assert all(r["motion_cosine"] for r in csv.DictReader(fh))


def test_missing_weights_message(dirs, capsys):
    assert main(_args(dirs)) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    for needle in (
        "I3D (Kinetics-400) weights not found",
        "i3d_torchscript.pt",
        "--i3d-weights",
        "SMOKE_VIDEO_I3D_WEIGHTS",
        "alexnet-owt-7be5be79.pth",
        "--alexnet-weights",
        "--lpips-weights",
        "--allow-random-backbones",
    ):
        assert needle in err
    assert not dirs["out"].exists()
    # a checkpoint in the wrong key layout is one clear line too
    torch.save({"branch0.weight": torch.zeros(1)}, dirs["out"].parent / "wrong.pt")
    assert main(_args(dirs, "--metrics", "fvd", "--i3d-weights", str(dirs["out"].parent / "wrong.pt"))) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a InceptionI3d (pytorch-i3d layout) checkpoint" in err
    assert "missing keys: Conv3d_1a_7x7" in err and "unexpected keys: branch0.weight" in err
    # the weight-free metrics still run
    assert main(_args(dirs, "--metrics", "psnr,ssim,physics")) == 0
    assert set(json.loads((dirs["out"] / "summary.json").read_text())["labels"]) == {"psnr", "ssim"}


def test_weights_from_files_are_labelled_as_the_real_metric(dirs, tmp_path, monkeypatch):
    g = torch.Generator().manual_seed(0)
    torch.save(InceptionI3d().init_random(g).state_dict(), tmp_path / "i3d.pt")
    torch.save(
        {k: torch.randn(v.shape, generator=g) * 0.05 for k, v in AlexNetFeatures().state_dict().items()},
        tmp_path / "alex_net.pth",
    )
    torch.save(
        {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1, generator=g) for i, c in enumerate(ALEXNET_CHANNELS)},
        tmp_path / "lin.pth",
    )
    monkeypatch.setenv("SMOKE_VIDEO_LPIPS_WEIGHTS", str(tmp_path / "lin.pth"))
    extra = (
        "--metrics",
        "fvd,lpips",
        "--fvd-bootstrap",
        "0",
        "--fvd-resolution",
        "32",
        "--i3d-weights",
        str(tmp_path / "i3d.pt"),
        "--alexnet-weights",
        str(tmp_path / "alex_net.pth"),
    )
    assert main(_args(dirs, *extra, preds=("ours",))) == 0
    summary = json.loads((dirs["out"] / "summary.json").read_text())
    assert summary["labels"] == {"fvd": "FVD[32px]", "lpips": "LPIPS"}  # not random-init, but a non-standard size
    assert "| Method | FVD[32px]↓ | LPIPS↓ |" in (dirs["out"] / "tables.md").read_text()
    assert str(tmp_path / "i3d.pt") in summary["weights"]["FVD[32px]"][0]
    assert "env SMOKE_VIDEO_LPIPS_WEIGHTS" in summary["weights"]["LPIPS"][1]


def test_metric_labels_name_every_departure_from_the_standard():
    real = WeightsSource("I3D (Kinetics-400)", Path("i3d.pt"), "flag")

    def fvd_label(source, **kwargs):
        return metric_labels(Backbones(i3d=I3DFeatureExtractor(torch.nn.Identity(), source, "x", **kwargs)))["fvd"]

    assert fvd_label(real) == "FVD"
    assert fvd_label(real, feature="pool") == "FVD[pool]"
    assert fvd_label(real, resolution=112) == "FVD[112px]"
    assert fvd_label(I3D_SPEC.random_init(), feature="pool", resolution=64) == "FVD[random-I3D,pool,64px]"
    lpips = LPIPSAlex()
    lpips.sources = (WeightsSource("AlexNet (ImageNet)", Path("alex.pth"), "flag"), LPIPS_SPEC.random_init())
    assert metric_labels(Backbones(lpips=lpips))["lpips"] == "LPIPS[random-lin]"
