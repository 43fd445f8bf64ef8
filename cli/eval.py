"""`smoke-video eval`: FVD, LPIPS, PSNR, SSIM (Tables 7.1/7.2) and physics metrics of generated videos vs references."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from smoke_video.cli.errors import CLIError
from smoke_video.cli.output_dir import check_output_dir


if TYPE_CHECKING:
    from smoke_video.eval.evaluate import Backbones


EPILOG = """\
Videos are mp4, gif, .npz/.npy arrays (F, H, W[, 3], uint8 or float in [0, 1]), zips of PNG
frames or folders of frames, matched by file stem; also our own outputs, named by folder:
generate and simulate output folders and dataset scenes. A dataset folder (e.g. --ref data/tiny)
gives the scenes of --split; its psi is the default --psi. Missing weights are an error that names the files looked for;
--allow-random-backbones substitutes random-init networks whose outputs are labelled, e.g.
FVD[random-I3D], for testing only. Environment: SMOKE_VIDEO_I3D_WEIGHTS,
SMOKE_VIDEO_LPIPS_WEIGHTS, SMOKE_VIDEO_ALEXNET_WEIGHTS, TORCH_HOME (hub cache).
"""


COMMAND = "eval"
HELP = "evaluate generated videos against references (FVD, LPIPS, PSNR, SSIM, physics)"
DESCRIPTION = __doc__
PARSER_OPTIONS = {"epilog": EPILOG, "formatter_class": argparse.RawDescriptionHelpFormatter}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--pred", action="append", required=True, metavar="NAME=DIR", help="a method's videos (repeatable)"
    )
    parser.add_argument(
        "--ref", required=True, metavar="DIR", help="reference (ground-truth) videos, or a dataset folder"
    )
    parser.add_argument(
        "--split",
        default="test",
        choices=("train", "val", "test"),
        help="the scenes read from dataset folders (default: test)",
    )
    parser.add_argument(
        "--psi",
        metavar="DIR",
        help="stream functions (F, H, W) .npy/.npz by name, for motion adherence (default: --ref's, if a dataset)",
    )
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="output folder: per_video.csv, summary.json, tables.md"
    )
    parser.add_argument(
        "--metrics",
        default="fvd,lpips,psnr,ssim,physics",
        help="comma-separated subset of fvd,lpips,psnr,ssim,physics",
    )
    parser.add_argument(
        "--i3d-weights",
        metavar="PATH",
        help="Kinetics-400 I3D: a pytorch-i3d state dict (.pt/.pth read weights-only, or .safetensors)",
    )
    parser.add_argument(
        "--i3d-torchscript",
        metavar="FILE",
        help="run this TorchScript I3D (e.g. StyleGAN-V's i3d_torchscript.pt): executable code, so only on this "
        "explicit opt-in naming the file",
    )
    parser.add_argument(
        "--lpips-weights", metavar="PATH", help="LPIPS v0.1 linear layers (lpips' weights/v0.1/alex.pth)"
    )
    parser.add_argument(
        "--alexnet-weights", metavar="PATH", help="torchvision ImageNet AlexNet (alexnet-owt-7be5be79.pth)"
    )
    parser.add_argument(
        "--allow-random-backbones",
        action="store_true",
        help="use labelled random-init networks where weights are missing (testing only)",
    )
    for flag, choices, help_text in (
        ("--resize", ("none", "ref"), "'ref': resize predictions to the reference size (default: sizes must match)"),
        (
            "--frames",
            ("strict", "truncate"),
            "'truncate': cut both to the shorter length (default: lengths must match)",
        ),
    ):
        parser.add_argument(flag, choices=choices, default=choices[0], help=help_text)
    parser.add_argument(
        "--allow-few-frames",
        action="store_true",
        help="with --frames truncate: compare a pair even where the shorter video has under half the longer's frames",
    )
    parser.add_argument("--no-hints", action="store_true", help=argparse.SUPPRESS)  # reproduce: not its flags
    parser.add_argument(
        "--fvd-bootstrap",
        type=int,
        default=100,
        metavar="N",
        help="bootstrap resamples for the FVD 95%% interval (0 = none)",
    )
    parser.add_argument(
        "--fvd-features",
        choices=("logits", "pool"),
        default="logits",
        help="I3D features: 400 logits (FVD standard) or 1024 pool (labelled FVD[pool])",
    )
    parser.add_argument(
        "--fvd-resolution",
        type=int,
        default=224,
        metavar="PX",
        help="I3D input size (224 = standard; anything else is labelled)",
    )
    parser.add_argument(
        "--flow", choices=("dis", "farneback"), default="dis", help="optical flow for the physics metrics"
    )
    parser.add_argument(
        "--mask-threshold", type=float, default=0.1, help="smoke = |luminance - background| above this"
    )
    parser.add_argument("--cache-dir", metavar="DIR", help="feature cache (default: OUT/feature_cache)")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the feature cache")
    parser.add_argument("--device", default="cpu", help="torch device for I3D and LPIPS (default cpu)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap and of random-init backbones")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


MAX_BOOTSTRAP = 100_000  # resamples of the FVD interval (each is one Frechet distance)
MAX_FVD_RESOLUTION = 1024  # I3D input side; 224 is the standard
REPORT_FILES = ("per_video.csv", "summary.json", "tables.md")


def _check_device(device: str) -> None:
    """A torch device string that exists here; else a CLIError naming --device."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise CLIError(f"--device: expected a torch device such as cpu or cuda:0, got {device!r} ({err})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise CLIError(f"--device: expected an available device, got {device!r} (CUDA is not available here)")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise CLIError(f"--device: expected a CUDA index below {torch.cuda.device_count()}, got {device!r}")


def parse_preds(values: list[str]) -> dict[str, Path]:
    preds: dict[str, Path] = {}
    for value in values:
        name, sep, directory = value.partition("=")
        if not sep or not name or not directory:
            raise CLIError(f"--pred: expected NAME=DIR, got {value!r}")
        if name in preds:
            raise CLIError(f"--pred: expected distinct method names, got {name!r} twice")
        if name == "reference":
            raise CLIError("--pred: 'reference' is reserved for the reference set's own physics row")
        if not Path(directory).is_dir():
            raise CLIError(f"--pred {name}: expected a directory, got {directory} (not a directory)")
        preds[name] = Path(directory)
    return preds


def load_backbones(args: argparse.Namespace, metrics: tuple[str, ...]) -> Backbones:
    """Resolve and load I3D / LPIPS once; one CLIError naming every missing file unless random backbones are allowed."""
    import torch

    from smoke_video.eval.evaluate import Backbones
    from smoke_video.eval.i3d import I3DFeatureExtractor
    from smoke_video.eval.lpips import LPIPSAlex
    from smoke_video.eval.weights import (
        ALEXNET_SPEC,
        I3D_SPEC,
        LPIPS_SPEC,
        CheckpointKeyError,
        MissingWeightsError,
        WeightsSource,
        resolve_weights,
    )

    if args.i3d_weights and args.i3d_torchscript:
        raise CLIError("--i3d-weights / --i3d-torchscript: expected at most one I3D file, got both")
    torchscript = None
    if args.i3d_torchscript and "fvd" in metrics:
        from smoke_video.eval.i3d import is_torchscript

        torchscript = Path(args.i3d_torchscript).expanduser()
        if not torchscript.is_file():
            raise CLIError(f"--i3d-torchscript: expected a TorchScript file, got {str(torchscript)!r} (not a file)")
        if not is_torchscript(torchscript):
            raise CLIError(
                f"--i3d-torchscript: expected a TorchScript archive, got {str(torchscript)!r} "
                "(not one; a state dict goes to --i3d-weights)"
            )
    wanted = {I3D_SPEC: str(torchscript) if torchscript else args.i3d_weights} if "fvd" in metrics else {}
    if "lpips" in metrics:
        wanted.update({ALEXNET_SPEC: args.alexnet_weights, LPIPS_SPEC: args.lpips_weights})
    sources, missing = {}, []
    for spec, explicit in wanted.items():
        try:
            sources[spec] = resolve_weights(spec, explicit)
        except MissingWeightsError as err:
            missing.append(str(err))
            sources[spec] = spec.random_init()
    if missing and not args.allow_random_backbones:
        raise CLIError(
            "missing backbone weights (expected a file for each metric asked for): "
            + " | ".join(missing)
            + " | (or leave those metrics out with --metrics, or pass --allow-random-backbones for labelled test-only numbers)"
        )
    backbones = Backbones()
    try:
        if I3D_SPEC in sources:
            source = sources[I3D_SPEC]
            if torchscript is not None:
                source = WeightsSource(source.backbone, source.path, "flag --i3d-torchscript")
            backbones.i3d = I3DFeatureExtractor.from_source(
                source,
                seed=args.seed,
                allow_torchscript=torchscript is not None and source.path == torchscript,
                feature=args.fvd_features,
                resolution=args.fvd_resolution,
                device=args.device,
            )
        if LPIPS_SPEC in sources:
            generator = torch.Generator().manual_seed(args.seed)
            lpips = LPIPSAlex.from_sources(sources[ALEXNET_SPEC], sources[LPIPS_SPEC], generator)
            backbones.lpips = lpips.to(args.device)
    except (CheckpointKeyError, ValueError) as err:
        raise CLIError(str(err)) from None
    except RuntimeError as err:  # e.g. a TorchScript file torch cannot load
        raise CLIError(f"could not load a backbone: {' '.join(str(err).split())[:300]}") from None
    return backbones


def run(args: argparse.Namespace) -> int:
    from smoke_video.eval.evaluate import ALL_METRICS, EvalConfig, MatchError, evaluate
    from smoke_video.eval.feature_cache import FeatureCache
    from smoke_video.eval.physics import PhysicsConfig
    from smoke_video.eval.report import write_reports

    metrics = tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    bad = [m for m in metrics if m not in ALL_METRICS]
    if bad or not metrics:
        raise CLIError(
            f"--metrics: expected a comma-separated subset of {','.join(ALL_METRICS)}, got {args.metrics!r}"
        )
    preds = parse_preds(args.pred)
    if not Path(args.ref).is_dir():
        raise CLIError(f"--ref: expected a directory, got {args.ref} (not a directory)")
    if args.psi is not None and not Path(args.psi).is_dir():
        raise CLIError(f"--psi: expected a directory, got {args.psi} (not a directory)")
    if not 0 <= args.fvd_bootstrap <= MAX_BOOTSTRAP:
        raise CLIError(f"--fvd-bootstrap: expected N in [0, {MAX_BOOTSTRAP}], got {args.fvd_bootstrap}")
    if not 32 <= args.fvd_resolution <= MAX_FVD_RESOLUTION:
        raise CLIError(f"--fvd-resolution: expected 32 to {MAX_FVD_RESOLUTION} px, got {args.fvd_resolution}")
    if not 0.0 <= args.mask_threshold < 1.0:  # NaN fails this too
        raise CLIError(f"--mask-threshold: expected a value in [0, 1), got {args.mask_threshold}")
    if not 0 <= args.seed <= 2**63 - 1:
        raise CLIError(f"--seed: expected an integer in [0, 2**63 - 1], got {args.seed}")
    _check_device(args.device)
    out = check_output_dir(args.out)  # before any compute: a read-only or file --out fails now, not at the end
    for name in REPORT_FILES:
        if (out / name).is_dir():
            raise CLIError(f"--out: expected {out / name} to be a file (or absent), got a directory")
    psi = args.psi
    if psi is None:
        from smoke_video.sim.dataset_reader import is_dataset

        psi = args.ref if is_dataset(args.ref) else None
    backbones = load_backbones(args, metrics)
    config = EvalConfig(
        metrics=metrics,
        resize=args.resize,
        frames=args.frames,
        allow_few_frames=args.allow_few_frames,
        fvd_bootstrap=args.fvd_bootstrap,
        seed=args.seed,
        physics=PhysicsConfig(flow_method=args.flow, mask_threshold=args.mask_threshold),
    )
    cache = FeatureCache(None if args.no_cache else Path(args.cache_dir or Path(args.out) / "feature_cache"))
    try:
        result = evaluate(
            args.ref, preds, psi, config, backbones, cache, progress=not args.no_progress, split=args.split
        )
    except (MatchError, FileNotFoundError) as err:
        hint = getattr(err, "hint", None)
        raise CLIError(f"{err} ({hint})" if hint and not args.no_hints else str(err)) from None
    except ValueError as err:  # a file that is not a readable video / psi
        raise CLIError(f"bad input: {' '.join(str(err).split())}") from None
    paths = write_reports(args.out, result.rows, result.summary)
    for metric, sources in result.summary["weights"].items():
        print(f"{metric}: {'; '.join(sources)}", file=sys.stderr)
    print(f"wrote {paths['csv']}, {paths['json']}, {paths['markdown']}")
    return 0
