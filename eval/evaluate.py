"""Evaluate sets of generated videos against references: matching, shape policies, per-video metrics, FVD.

File reading lives here (the CLI's back end); metrics stay pure functions in their own modules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from smoke_video.eval.feature_cache import FeatureCache
from smoke_video.eval.fvd import fvd_with_bootstrap
from smoke_video.eval.i3d import FVD_CLIP_LEN, FVD_RESOLUTION, I3DFeatureExtractor
from smoke_video.eval.lpips import LPIPSAlex
from smoke_video.eval.physics import PhysicsConfig, video_physics
from smoke_video.eval.psnr_ssim import SSIM_WINDOW, psnr_video, ssim_video
from smoke_video.eval.video_io import VideoEntry, content_digest, list_psi, list_videos, read_psi, read_video
from smoke_video.sim.dataset_reader import is_dataset


ALL_METRICS = ("fvd", "lpips", "psnr", "ssim", "physics")
RESIZE_POLICIES = ("none", "ref")
FRAME_POLICIES = ("strict", "truncate")
REFERENCE = "reference"  # method name of the reference set's own physics row


class MatchError(ValueError):
    """The prediction, reference and ψ sets do not line up; the message lists every problem at once.

    `hint` names the `eval` options that would allow the mismatches (the eval command adds it to its message;
    a command that runs eval for the user, without those options, leaves it out)."""

    def __init__(self, message: str, hint: str | None = None) -> None:
        super().__init__(message)
        self.hint = hint


@dataclass(frozen=True)
class EvalConfig:
    metrics: tuple[str, ...] = ALL_METRICS  # which metrics to compute
    resize: str = "none"  # "none": frame sizes must match; "ref": resize predictions to the reference size
    frames: str = "strict"  # "strict": frame counts must match; "truncate": cut both to the shorter
    # under "truncate", a pair whose shorter video has under this fraction of the longer one's frames is refused
    min_frame_fraction: float = 0.5
    allow_few_frames: bool = False  # compare such pairs anyway
    fvd_bootstrap: int = 100  # bootstrap resamples for the FVD interval (0 = none)
    seed: int = 0  # seed of the bootstrap generator
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)  # optical flow and smoke mask settings

    def __post_init__(self) -> None:
        bad = [m for m in self.metrics if m not in ALL_METRICS]
        if bad or not self.metrics:
            raise ValueError(f"EvalConfig: expected metrics from {ALL_METRICS}, got {self.metrics}")
        if self.resize not in RESIZE_POLICIES or self.frames not in FRAME_POLICIES:
            raise ValueError(
                f"EvalConfig: expected resize in {RESIZE_POLICIES} and frames in {FRAME_POLICIES}, "
                f"got {self.resize!r} and {self.frames!r}"
            )


@dataclass
class Backbones:
    i3d: I3DFeatureExtractor | None = None  # FVD features (None when FVD is not requested)
    lpips: LPIPSAlex | None = None  # LPIPS network (None when LPIPS is not requested)


def metric_labels(backbones: Backbones) -> dict[str, str]:
    """Output names: 'FVD', 'LPIPS', or labelled ones such as 'FVD[random-I3D]' that can never pass for the real metric."""
    labels = {"psnr": "PSNR", "ssim": "SSIM"}
    if backbones.i3d is not None:
        tags = ["random-I3D"] if backbones.i3d.is_random else []
        if backbones.i3d.feature != "logits":  # the FVD literature's features are the 400 logits
            tags.append(backbones.i3d.feature)
        if backbones.i3d.resolution != FVD_RESOLUTION:
            tags.append(f"{backbones.i3d.resolution}px")
        labels["fvd"] = "FVD" + (f"[{','.join(tags)}]" if tags else "")
    if backbones.lpips is not None:
        parts = [("AlexNet", backbones.lpips.sources[0]), ("lin", backbones.lpips.sources[1])]
        random = [name for name, src in parts if src.is_random]
        labels["lpips"] = "LPIPS" + (f"[random-{'+'.join(random)}]" if random else "")
    return labels


def match_sets(
    ref_dir: str | Path,
    preds: dict[str, str | Path],
    psi_dir: str | Path | None,
    metrics: tuple[str, ...] = ALL_METRICS,
    split: str | None = None,
) -> tuple[list[str], dict[str, VideoEntry], dict[str, dict[str, VideoEntry]], dict[str, Path]]:
    """Names shared by the reference and every prediction set (and ψ); raises one MatchError listing all mismatches.

    `split` picks the scenes of any set that is a dataset folder (config.json + manifest.jsonl).
    """
    problems: list[str] = []
    ref = list_videos(ref_dir, split)
    if not ref:
        if split is not None and is_dataset(ref_dir):
            problems.append(f"--ref {ref_dir}: expected scenes in the dataset's {split!r} split (--split), got none")
        else:
            problems.append(f"--ref {ref_dir}: no videos found (mp4, gif, npz, npy, zip, folders of frames or scenes)")
    pred_sets = {method: list_videos(d, split) for method, d in preds.items()}
    for method, entries in pred_sets.items():
        missing = sorted(set(ref) - set(entries))
        extra = sorted(set(entries) - set(ref))
        if missing:
            problems.append(
                f"--pred {method}: expected every --ref name, got {len(missing)} missing video(s) present in --ref: "
                f"{', '.join(missing)}"
            )
        if extra:
            problems.append(
                f"--pred {method}: expected only --ref names, got {len(extra)} video(s) not in --ref: {', '.join(extra)}"
            )
    psi: dict[str, Path] = {}
    if psi_dir is not None:
        psi = list_psi(psi_dir, split)
        missing = sorted(set(ref) - set(psi))
        if missing:
            problems.append(
                f"--psi {psi_dir}: expected a psi for every --ref name, got none (.npy/.npz) for: {', '.join(missing)}"
            )
    if "fvd" in metrics and 0 < len(ref) < 2:
        problems.append(f"--ref {ref_dir}: FVD needs at least 2 videos per set, got {len(ref)}")
    if problems:
        raise MatchError("; ".join(problems))
    return sorted(ref), ref, pred_sets, psi


def check_shapes(
    names: list[str], ref: dict[str, VideoEntry], pred_sets: dict[str, dict[str, VideoEntry]], config: EvalConfig
) -> None:
    """Read every video once; raise one MatchError listing length/size mismatches not covered by the policies."""
    problems: list[str] = []
    ref_shapes = {n: read_video(ref[n].path).shape for n in names}
    for method, entries in pred_sets.items():
        for n in names:
            fp, hp, wp, _ = read_video(entries[n].path).shape
            fr, hr, wr, _ = ref_shapes[n]
            if fp != fr and config.frames == "strict":
                problems.append(f"{method}/{n}: {fp} frames vs {fr} in --ref")
            elif (
                config.frames == "truncate"
                and not config.allow_few_frames
                and min(fp, fr) < config.min_frame_fraction * max(fp, fr)
            ):
                problems.append(
                    f"{method}/{n}: truncating would compare {min(fp, fr)} of {max(fp, fr)} frames "
                    f"(under {config.min_frame_fraction:.0%}; {fp} frames vs {fr} in --ref)"
                )
            if (hp, wp) != (hr, wr) and config.resize == "none":
                problems.append(f"{method}/{n}: {hp}x{wp} px vs {hr}x{wr} in --ref")
            if "fvd" in config.metrics and min(fp, fr) < FVD_CLIP_LEN:
                problems.append(f"{method}/{n}: FVD needs >= {FVD_CLIP_LEN} frames, got {min(fp, fr)}")
            if "lpips" in config.metrics and min(hr, wr) < 32:
                problems.append(f"{method}/{n}: LPIPS needs frames >= 32x32 px, got {hr}x{wr}")
            if "ssim" in config.metrics and min(hr, wr) < SSIM_WINDOW:
                problems.append(f"{method}/{n}: SSIM needs frames >= {SSIM_WINDOW}x{SSIM_WINDOW} px, got {hr}x{wr}")
    if problems:
        hint = (
            "frame-count and size mismatches can be allowed with --frames truncate / --resize ref, a comparison "
            "of under half the frames with --allow-few-frames"
        )
        raise MatchError(f"{len(problems)} problem(s) with the video shapes: " + "; ".join(problems), hint)


def apply_policies(pred: np.ndarray, ref: np.ndarray, config: EvalConfig) -> tuple[np.ndarray, np.ndarray]:
    """Make a (pred, ref) pair comparable: truncate to the shorter length and/or resize pred to the reference size."""
    if pred.shape[0] != ref.shape[0] and config.frames == "truncate":
        n = min(pred.shape[0], ref.shape[0])
        pred, ref = pred[:n], ref[:n]
    if pred.shape[1:3] != ref.shape[1:3] and config.resize == "ref":
        t = torch.from_numpy(pred).permute(0, 3, 1, 2)  # (F, 3, H, W)
        t = F.interpolate(t, size=ref.shape[1:3], mode="bilinear", align_corners=False, antialias=True)
        pred = t.clamp(0, 1).permute(0, 2, 3, 1).contiguous().numpy()
    if pred.shape != ref.shape:
        raise MatchError(
            f"expected matching video shapes after the --frames/--resize policies, got {pred.shape} and {ref.shape}"
        )
    return pred, ref


def _psi_for(path: Path | None, n_frames: int, config: EvalConfig) -> np.ndarray | None:
    """ψ of a video (None without one); under `--frames truncate` a per-frame ψ is cut to the video's length too."""
    if path is None:
        return None
    psi = read_psi(path)
    return psi[:n_frames] if config.frames == "truncate" and psi.shape[0] > n_frames else psi


def _chw(video: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(video)).permute(0, 3, 1, 2)  # (F, H, W, 3) -> (F, 3, H, W)


def _i3d_features(extractor: I3DFeatureExtractor, video: np.ndarray, digest: str, cache: FeatureCache) -> np.ndarray:
    key = f"{extractor.identity}|input{'x'.join(map(str, video.shape))}"
    cached = cache.get(digest, key)
    if cached is not None:
        return cached
    feats = extractor(_chw(video))
    cache.put(digest, key, feats)
    return feats


def _mean_std(values: list[float]) -> dict[str, float | int | None]:
    """Mean and sample standard deviation (ddof = 1) over videos; non-finite entries are excluded and counted."""
    arr = np.asarray(values, dtype=np.float64)
    finite = arr[np.isfinite(arr)]
    mean = float(finite.mean()) if finite.size else None
    std = float(finite.std(ddof=1)) if finite.size > 1 else None
    return {"mean": mean, "std": std, "n": int(finite.size), "n_nonfinite": int(arr.size - finite.size)}


@dataclass
class EvalResult:
    rows: list[dict] = field(default_factory=list)  # one dict per (method, video), incl. the reference's physics rows
    summary: dict = field(default_factory=dict)  # JSON-ready aggregates, weights used and settings


def evaluate(
    ref_dir: str | Path,
    preds: dict[str, str | Path],
    psi_dir: str | Path | None,
    config: EvalConfig,
    backbones: Backbones,
    cache: FeatureCache,
    progress: bool = True,
    split: str | None = None,
) -> EvalResult:
    """Per-video PSNR/SSIM/LPIPS/physics and per-method FVD of every prediction set against the reference set.

    Any of the folders may be a dataset (its `split` scenes are the videos, named by scene).
    """
    names, ref, pred_sets, psi_files = match_sets(ref_dir, preds, psi_dir, config.metrics, split)
    check_shapes(names, ref, pred_sets, config)
    labels = {k: v for k, v in metric_labels(backbones).items() if k in config.metrics}
    want = set(config.metrics)
    result = EvalResult()
    ref_digests = {n: content_digest(ref[n].path) for n in names}
    ref_memo: dict[tuple, np.ndarray] = {}  # (name, shape) -> reference features, shared across methods
    ref_feats: dict[str, list[np.ndarray]] = {m: [] for m in pred_sets}
    pred_feats: dict[str, list[np.ndarray]] = {m: [] for m in pred_sets}
    bar = tqdm(total=len(names) * (len(pred_sets) + 1), desc="eval", unit="video", disable=not progress)
    if "physics" in want:
        for n in names:
            video = read_video(ref[n].path)
            psi = _psi_for(psi_files.get(n), video.shape[0], config)
            physics = video_physics(video, psi, config.physics)
            result.rows.append({"method": REFERENCE, "video": n, "frames": int(video.shape[0]), **physics})
            bar.update(1)
    else:
        bar.update(len(names))
    for method, entries in pred_sets.items():
        for n in names:
            pred, ref_video = apply_policies(read_video(entries[n].path), read_video(ref[n].path), config)
            row: dict = {"method": method, "video": n, "frames": int(pred.shape[0])}  # frames compared
            p, r = _chw(pred), _chw(ref_video)
            if "psnr" in want:
                row[labels["psnr"]] = psnr_video(p, r)
            if "ssim" in want:
                row[labels["ssim"]] = ssim_video(p, r)
            if "lpips" in want:
                row[labels["lpips"]] = float(backbones.lpips.distance(p, r).mean())
            if "physics" in want:
                psi = _psi_for(psi_files.get(n), pred.shape[0], config)
                row.update(video_physics(pred, psi, config.physics))
            if "fvd" in want:
                pred_feats[method].append(_i3d_features(backbones.i3d, pred, content_digest(entries[n].path), cache))
                memo_key = (n, ref_video.shape)
                if memo_key not in ref_memo:
                    ref_memo[memo_key] = _i3d_features(backbones.i3d, ref_video, ref_digests[n], cache)
                ref_feats[method].append(ref_memo[memo_key])
            result.rows.append(row)
            bar.update(1)
    bar.close()
    result.summary = summarize(result.rows, pred_sets, names, ref_feats, pred_feats, labels, config, backbones, cache)
    return result


def summarize(
    rows: list[dict],
    pred_sets: dict[str, dict[str, VideoEntry]],
    names: list[str],
    ref_feats: dict[str, list[np.ndarray]],
    pred_feats: dict[str, list[np.ndarray]],
    labels: dict[str, str],
    config: EvalConfig,
    backbones: Backbones,
    cache: FeatureCache,
) -> dict:
    """Aggregates per method (mean/std over videos, FVD with bootstrap), the weights each metric used, and settings."""
    rng = np.random.default_rng(config.seed)
    per_video_keys = [labels[m] for m in ("lpips", "psnr", "ssim") if m in config.metrics]
    physics_keys = sorted({k for r in rows for k in r} - {"method", "video", "frames", *per_video_keys})
    methods: dict[str, dict] = {}
    for method in [*pred_sets, REFERENCE]:
        mrows = [r for r in rows if r["method"] == method]
        if not mrows:
            continue
        frames = [r["frames"] for r in mrows if "frames" in r]
        entry: dict = {"n_videos": len(mrows)}
        if frames:  # frames compared per video (after --frames truncate)
            entry["frames"] = {
                "min": min(frames),
                "max": max(frames),
                "per_video": {r["video"]: r["frames"] for r in mrows},
            }
        for key in per_video_keys if method != REFERENCE else []:
            entry[key] = _mean_std([r[key] for r in mrows])
        if physics_keys:
            entry["physics"] = {k: _mean_std([r.get(k, math.nan) for r in mrows]) for k in physics_keys}
        if "fvd" in config.metrics and method != REFERENCE:
            refs = np.stack(ref_feats[method])  # (N, D)
            res = fvd_with_bootstrap(np.stack(pred_feats[method]), refs, config.fvd_bootstrap, rng)
            entry[labels["fvd"]] = {
                "value": res.value,
                "ci95": [res.ci_low, res.ci_high] if res.n_bootstrap else None,
                "n_pred": res.n_pred,
                "n_ref": res.n_ref,
                "n_bootstrap": res.n_bootstrap,
                "feature_dim": int(refs.shape[1]),
            }
        methods[method] = entry
    weights: dict[str, list[str]] = {labels[m]: ["none (no network)"] for m in ("psnr", "ssim") if m in labels}
    if backbones.i3d is not None:
        weights[labels["fvd"]] = [backbones.i3d.source.describe()]
    if backbones.lpips is not None:
        weights[labels["lpips"]] = [s.describe() for s in backbones.lpips.sources]
    notes = []
    dim = next((len(f[0]) for f in pred_feats.values() if f), 0)
    if "fvd" in config.metrics and names and len(names) < dim:
        notes.append(
            f"{labels['fvd']} from {len(names)} videos per set (< feature dim {dim}): covariances are rank-deficient, values are biased upward and noisy"
        )
    if (
        backbones.i3d is not None
        and backbones.i3d.is_random
        or backbones.lpips is not None
        and backbones.lpips.is_random
    ):
        notes.append(
            "random-init backbones: the numbers labelled random-... are for testing and timing only, not comparable to published values"
        )
    return {
        "labels": labels,
        "methods": methods,
        "weights": weights,
        "settings": {
            "data_range": "RGB in [0, 1]",
            "psnr": "per frame, averaged per video; identical frames capped at 100 dB",
            "ssim": "per frame (Gaussian window 11, sigma 1.5, K1 0.01, K2 0.03, valid region), averaged per video",
            "lpips": "AlexNet v0.1, per frame, averaged per video",
            "fvd": f"I3D {backbones.i3d.feature if backbones.i3d else 'logits'} features of the first {FVD_CLIP_LEN} frames resized to {backbones.i3d.resolution if backbones.i3d else FVD_RESOLUTION}px, values in [-1, 1]; bootstrap {config.fvd_bootstrap} resamples, 95% percentile interval",
            "std": "sample standard deviation across videos (ddof = 1)",
            "resize": config.resize,
            "frames": config.frames,
            "physics": {
                "flow_method": config.physics.flow_method,
                "mask_threshold": config.physics.mask_threshold,
                "min_speed_frac": config.physics.min_speed_frac,
            },
        },
        "notes": notes,
        "feature_cache": {"hits": cache.hits, "misses": cache.misses, "dir": str(cache.root) if cache.root else None},
    }
