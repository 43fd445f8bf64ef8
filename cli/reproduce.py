"""`smoke-video reproduce`: Tables 7.1 and 7.2 on our data — ours vs AnimateDiff vs VidSketch, from data to tables.

Stages, each skipped when its output exists (so the command resumes):
1. train — the recipe's stages that are missing in `--runs` (the cpu recipe trains the VidSketch-style baseline
   `motion_control_sketch` beside ours with the same steps x batch), unless every method is given as a folder;
2. pipelines — `OUT/pipelines/<method>`: ours = the recipe's assembled pipeline; AnimateDiff = the same stages
   with the video stage *before* motion-control training (`video/final`: the same video U-Net, prompt and
   first-frame conditioning, its OMCM zero-initialised so it adds exactly nothing, and its first-frame channels
   given the first frame repeated instead of the ψ-advected guide — the paper's AnimateDiff baseline is the video
   model without motion control); VidSketch = the same stages with the sketch-trained
   OMCM (`motion_control_sketch/final`: the raw streamline sketch through the same T2I-style adapter); ours as
   written (where the recipe has `motion_control_psi`, as the cpu recipe does) = the same stages with the OMCM on
   ψ images and the first frame repeated, the dissertation's method without the physics guide;
3. generate — every test-split scene for each method and seed (`smoke-video generate --dataset`);
4. eval — one `smoke-video eval` per seed against the ground-truth clips (FVD/LPIPS with real weight files when
   given, else random backbones labelled as such);
5. report — `tables.md` (Table 7.1/7.2 layouts with the paper's figures beside ours, physics table with the
   ground truth), `figure.png` (sketch | ψ | ours | ours as written | AnimateDiff | VidSketch | truth), `summary.json`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from smoke_video.cli.errors import CLIError
from smoke_video.image_range import from_signed


# The video stage of each method but ours, in a recipe run: "ours as written" (the dissertation's OMCM on ψ images
# with the first frame repeated) only where the recipe trains it.
TRAINED_STAGE = {"ours_paper": "motion_control_psi", "animatediff": "video", "vidsketch": "motion_control_sketch"}


COMMAND = "reproduce"
HELP = "Tables 7.1/7.2 on our data: train what is missing, generate, evaluate, tables + figure"
DESCRIPTION = (
    "Reproduce the dissertation's comparison (ours vs AnimateDiff vs VidSketch) on a dataset: OUT/tables.md, "
    "OUT/figure.png, OUT/summary.json. Resumable: each stage is skipped when its output exists."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (its test split is evaluated)")
    parser.add_argument(
        "--runs", required=True, help="recipe run folder (smoke-video train --out); missing stages are trained"
    )
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--recipe", default="cpu", help="recipe of --runs (default: cpu)")
    parser.add_argument(
        "--method",
        action="append",
        default=[],
        metavar="NAME=FOLDER",
        help="a method's saved pipeline instead of --runs: NAME one of ours, ours_paper (the dissertation's method as "
        "written: an OMCM with the first frame repeated; from --runs where the recipe trains it), animatediff, "
        "vidsketch; FOLDER a "
        "SmokeVideoPipeline, or a MotionControlVideoPipeline (a video stage: combined with ours' sketch stages)",
    )
    parser.add_argument(
        "--no-train", action="store_true", help="never train: a method missing from --runs is an error"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="generation seeds (default: 0 1)")
    parser.add_argument("--num-frames", type=int, default=16, help="frames per video (default: 16)")
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help="denoising steps, as generate's --steps (default: each model's own: its video U-Net's, 25 for ψ)",
    )
    parser.add_argument(
        "--noise-correlation",
        type=float,
        default=None,
        help="frame correlation of every method's initial video noise, so all sample alike (default: ours' own, "
        "its U-Net's sampling_noise_correlation)",
    )
    parser.add_argument("--figure-rows", type=int, default=6, help="test sketches in figure.png (default: 6)")
    parser.add_argument("--quick", action="store_true", help="first look: 1 seed, 8 steps, PSNR/SSIM/physics only")
    parser.add_argument("--i3d-weights", default=None, help="I3D state dict for FVD (see `eval --help`)")
    parser.add_argument("--alexnet-weights", default=None, help="AlexNet weights for LPIPS")
    parser.add_argument("--lpips-weights", default=None, help="LPIPS linear layers")
    parser.add_argument(
        "--allow-random-backbones", action="store_true", help="FVD/LPIPS with random networks, labelled as such"
    )
    parser.add_argument("--parallel", type=int, default=2, help="training processes at once (default: 2)")


def _given_methods(items: list[str]) -> dict[str, Path]:
    from smoke_video.eval.comparison import METHODS

    given = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or name not in METHODS:
            raise CLIError(f"--method: expected NAME=FOLDER with NAME in {list(METHODS)}, got {item!r}")
        if not (Path(folder) / "model_index.json").is_file():
            raise CLIError(
                f"--method {name}: expected a saved SmokeVideoPipeline or MotionControlVideoPipeline folder, got "
                f"{folder!r} (no model_index.json)"
            )
        given[name] = Path(folder)
    return given


def _pipeline_class(folder: Path) -> str:
    name = json.loads((folder / "model_index.json").read_text()).get("_class_name")
    return name[-1] if isinstance(name, list) else str(name)


def combine_given(pipes: dict[str, Path], out: Path) -> dict[str, Path]:
    """Every given method as a whole pipeline: a video-stage folder joins ours' sketch stages; the baselines that
    must not see ψ (AnimateDiff) get the static guide (`assemble.STATIC_GUIDE`)."""
    from smoke_video.train.assemble import combine_video_stage

    combined = dict(pipes)
    for name, folder in pipes.items():
        stage = _pipeline_class(folder) == "MotionControlVideoPipeline"
        if stage and name == "ours":
            raise CLIError(f"--method ours: expected a SmokeVideoPipeline folder, got a video stage alone ({folder})")
        if stage and "ours" not in pipes:
            raise CLIError(f"--method {name}: a video stage alone ({folder}) needs --method ours=FOLDER to join")
        if stage or name == "animatediff":
            base = pipes["ours"] if stage else folder
            combined[name] = combine_video_stage(
                base, folder if stage else None, out / "pipelines" / name, static_guide=name == "animatediff"
            )
    return combined


def method_pipelines(args: argparse.Namespace, out: Path) -> dict[str, Path]:
    """Stage 1 + 2: a pipeline folder per method (trained or assembled when missing)."""
    from smoke_video.eval.comparison import REQUIRED_METHODS
    from smoke_video.train.assemble import assemble_pipeline
    from smoke_video.train.recipe import RecipeError, is_done, load_recipe, read_walls, run_stages

    pipes = _given_methods(args.method)
    missing = [m for m in REQUIRED_METHODS if m not in pipes]
    if not missing:
        return combine_given(pipes, out)
    runs = Path(args.runs)
    try:
        recipe = load_recipe(args.recipe)
    except RecipeError as err:
        raise CLIError(str(err)) from None
    if "ours_paper" not in pipes and TRAINED_STAGE["ours_paper"] in recipe.stages:
        missing.append("ours_paper")  # the paper's method as written, beside ours, when the recipe trains it
    needed = {"ours": list(recipe.assemble_refs())} | {m: [stage] for m, stage in TRAINED_STAGE.items()}
    for method in missing:
        absent = [s for s in needed[method] if s not in recipe.stages]
        if absent:
            raise CLIError(
                f"--recipe {recipe.name}: expected stages {absent} for method {method!r}, got a recipe without them"
            )
    undone = sorted({s for m in missing for s in needed[m] if not is_done(runs, s)})
    if undone and args.no_train:
        raise CLIError(
            f"--runs: expected finished stages {undone} in {str(runs)!r} for methods {missing} (--no-train), got none; "
            "train them (smoke-video train) or give --method NAME=FOLDER"
        )
    if undone:
        want = sorted({s for m in missing for s in needed[m]} | {d for s in undone for d in _ancestors(recipe, s)})
        print(f"training the missing stages {undone} (recipe {recipe.name})")
        try:
            run_stages(recipe, Path(args.data), runs, parallel=args.parallel, only=want)  # records its walls
        except RecipeError as err:
            raise CLIError(str(err)) from None
    pipes = combine_given(pipes, out)
    walls = read_walls(runs)
    for method in missing:
        if method == "ours":
            pipes[method] = assemble_pipeline(recipe, Path(args.data), runs, walls)
        else:
            pipes[method] = assemble_pipeline(
                recipe,
                Path(args.data),
                runs,
                walls,
                video_stage=TRAINED_STAGE[method],
                target=out / "pipelines" / method,
                static_guide=method == "animatediff",  # the video model without any of ψ's motion control
            )
    return pipes


def _ancestors(recipe, stage: str) -> set[str]:
    found: set[str] = set()
    for dep in recipe.needs(stage):
        found |= {dep} | _ancestors(recipe, dep)
    return found


def _cli(argv: list[str]) -> None:
    from smoke_video.cli.main import main as cli_main

    print("$ smoke-video " + " ".join(argv))
    code = cli_main(argv)
    if code:
        raise CLIError(f"`smoke-video {argv[0]}` failed (exit {code}); see its message above")


def noise_correlation_of(pipeline: Path) -> float | None:
    """The noise correlation a saved pipeline folder samples with by default (None: no video U-Net config there)."""
    from types import SimpleNamespace

    from smoke_video.models.unet_motion_control import default_noise_correlation

    config = Path(pipeline) / "unet" / "config.json"
    if not config.is_file():
        return None
    return default_noise_correlation(SimpleNamespace(**json.loads(config.read_text())))


def generate_all(
    args: argparse.Namespace,
    pipes: dict[str, Path],
    out: Path,
    seeds: list[int],
    steps: int | None,
    noise_correlation: float | None,
) -> dict:
    """Stage 3: OUT/generated/<method>/seed-<s>/<scene>/ for every test scene (skipped when done), every method
    sampled with `noise_correlation` (None: each model's own)."""
    folders: dict[str, dict[int, Path]] = {}
    for method, pipe in pipes.items():
        for seed in seeds:
            folder = out / "generated" / method / f"seed-{seed}"
            done = folder / ".done"
            if not done.is_file():
                _cli(
                    [
                        "generate",
                        "--dataset",
                        args.data,
                        "--split",
                        "test",
                        "--pipeline",
                        str(pipe),
                        "--seed",
                        str(seed),
                    ]
                    + ["--num-frames", str(args.num_frames), "--out", str(folder)]
                    + ([] if steps is None else ["--steps", str(steps)])
                    + ([] if noise_correlation is None else ["--noise-correlation", str(noise_correlation)])
                )
                done.write_text("")
            folders.setdefault(method, {})[seed] = folder
    return folders


def evaluate_all(args: argparse.Namespace, folders: dict, out: Path, seeds: list[int], metrics: str) -> list[dict]:
    """Stage 4: one eval per seed of every method against the test clips; returns the summaries."""
    summaries = []
    for seed in seeds:
        folder = out / "eval" / f"seed-{seed}"
        if not (folder / "summary.json").is_file():
            argv = ["eval", "--ref", args.data, "--split", "test", "--frames", "truncate", "--metrics", metrics]
            argv.append("--no-hints")  # eval's own options are not reproduce's: its message must not suggest them
            argv.append("--allow-few-frames")  # the length compared is its own --num-frames
            for method in folders:
                argv += ["--pred", f"{method}={folders[method][seed]}"]
            for flag in ("i3d_weights", "alexnet_weights", "lpips_weights"):
                if getattr(args, flag):
                    argv += [f"--{flag.replace('_', '-')}", getattr(args, flag)]
            if args.allow_random_backbones:
                argv.append("--allow-random-backbones")
            _cli(argv + ["--out", str(folder)])
        summaries.append(json.loads((folder / "summary.json").read_text()))
    return summaries


def comparison_figure(data: str, folders: dict, seed: int, rows: int) -> "np.ndarray":  # noqa: F821
    """sketch | ψ image | 3 frames of ours | ours as written | AnimateDiff | VidSketch | ground truth, one row per
    test scene (the methods that ran)."""
    import numpy as np

    from smoke_video.contact_sheet import contact_sheet
    from smoke_video.eval.video_io import read_video
    from smoke_video.sim.dataset_reader import SmokeDataset

    order = [m for m in ("ours", "ours_paper", "animatediff", "vidsketch") if m in folders]
    scenes = sorted(p.name for p in folders[order[0]][seed].iterdir() if p.is_dir())[:rows]
    truth = SmokeDataset(data, "video", split="test")
    gt_videos = {}
    for i in range(len(truth)):
        sample = truth[i]
        if sample["scene"] in scenes and sample["scene"] not in gt_videos:
            gt_videos[sample["scene"]] = from_signed(sample["video"].permute(0, 2, 3, 1).numpy())
    grid, labels = [], ["sketch", "psi"]
    for name in order + ["ground truth"]:
        labels += [f"{name} {k}" for k in ("start", "mid", "end")]
    for scene in scenes:
        base = folders[order[0]][seed] / scene
        from PIL import Image

        sketch = base / "sketch.png" if (base / "sketch.png").is_file() else base / "masked_sketch.png"
        row = [np.asarray(Image.open(sketch))]
        row.append(np.asarray(Image.open(base / "psi.png")))
        for method in order:
            video = read_video(folders[method][seed] / scene / "video.mp4")  # (F, H, W, 3) in [0, 1]
            row += [video[j] for j in np.linspace(0, len(video) - 1, 3).round().astype(int)]
        gt = gt_videos.get(scene)
        row += [gt[j] for j in np.linspace(0, len(gt) - 1, 3).round().astype(int)] if gt is not None else []
        grid.append(row)
    return contact_sheet(grid, labels, cell=80)


def run(args: argparse.Namespace) -> int:
    from smoke_video.atomic import atomic_write_text
    from smoke_video.cli.output_dir import prepare_output_dir
    from smoke_video.contact_sheet import write_png
    from smoke_video.eval.comparison import aggregate, comparison_markdown, shape_check

    if not (Path(args.data) / "manifest.jsonl").is_file():
        raise CLIError(f"--data: expected a dataset folder (manifest.jsonl), got {args.data!r}")
    for flag, value in (
        ("--num-frames", args.num_frames),
        ("--steps", args.steps),
        ("--figure-rows", args.figure_rows),
    ):
        if value is not None and value < 1:
            raise CLIError(f"{flag}: expected an integer >= 1, got {value}")
    if args.noise_correlation is not None and not 0.0 <= args.noise_correlation < 1.0:
        raise CLIError(f"--noise-correlation: expected a number in [0, 1), got {args.noise_correlation}")
    out = prepare_output_dir(args.out)
    start = time.monotonic()
    seeds = args.seeds[:1] if args.quick else list(dict.fromkeys(args.seeds))
    steps = min(args.steps or 8, 8) if args.quick else args.steps
    weighted = args.i3d_weights or args.alexnet_weights or args.allow_random_backbones
    metrics = "psnr,ssim,physics" if args.quick or not weighted else "fvd,lpips,psnr,ssim,physics"
    pipes = method_pipelines(args, out)
    # One noise prior for every method: --noise-correlation, else ours' own.
    correlation = args.noise_correlation if args.noise_correlation is not None else noise_correlation_of(pipes["ours"])
    folders = generate_all(args, pipes, out, seeds, steps, correlation)
    summaries = evaluate_all(args, folders, out, seeds, metrics)
    agg = aggregate(summaries)
    weights = summaries[0].get("weights", {})
    tables = comparison_markdown(agg, weights)
    checks = shape_check(agg)
    if checks:
        tables += "\n## Shape of the comparison (ours vs AnimateDiff)\n\n" + "".join(f"- {c}\n" for c in checks)
    atomic_write_text(out / "tables.md", tables)
    write_png(out / "figure.png", comparison_figure(args.data, folders, seeds[0], args.figure_rows))
    runs = Path(args.runs)
    commits = {}
    for stage_dir in sorted(runs.glob("*/final/training.json")) if runs.is_dir() else []:
        record = json.loads(stage_dir.read_text())
        commits[stage_dir.parent.parent.name] = record.get("commit") or record.get("git_commit")
    summary = {
        "aggregate": agg,
        "per_seed_eval": summaries,
        "seeds": seeds,
        "pipelines": {m: str(p) for m, p in pipes.items()},
        "run_commits": commits,
        "settings": {
            "num_frames": args.num_frames,
            "steps": steps,
            "noise_correlation": correlation,  # every method's (None: each model's own)
            "metrics": metrics,
            "quick": args.quick,
            "data": args.data,
        },
        "shape_check": checks,
        "wall_seconds": round(time.monotonic() - start, 1),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, sort_keys=True, default=str) + "\n")
    print(f"{out / 'tables.md'}, {out / 'figure.png'}, {out / 'summary.json'} ({summary['wall_seconds']:.0f} s)")
    return 0
