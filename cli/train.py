"""`smoke-video train`: run a training recipe (train/recipes/*.yaml) end to end.

Builds the dataset the recipe needs when `--data` holds none, runs every stage script in dependency order (in
parallel, one process per core), assembles the `SmokeVideoPipeline` folder with its model card and writes the
report. Rerunning the same command after a kill resumes: finished stages are skipped, an unfinished one restarts
from its latest checkpoint.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from smoke_video.cli.errors import CLIError


COMMAND = "train"
HELP = "train the whole stack with a recipe (dataset -> stages -> pipeline folder + report)"
DESCRIPTION = (
    "Run a training recipe: OUT/<stage>/ for each stage (checkpoints, logs, final/), OUT/pipeline (the "
    "SmokeVideoPipeline folder with its model card) and OUT/report (metrics, loss curves, samples). "
    "Resumable: rerun the same command after an interruption."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--recipe", default="cpu", help="a shipped recipe name (cpu, paper) or a YAML file (default: cpu)"
    )
    parser.add_argument(
        "--data", required=True, help="dataset folder; built with the recipe's dataset preset if empty"
    )
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--parallel", type=int, default=2, help="stage processes at once (default: 2, one per core)")
    parser.add_argument("--workers", type=int, default=2, help="dataset build worker processes (default: 2)")
    parser.add_argument(
        "--input",
        action="append",
        default=[],
        metavar="NAME=FOLDER",
        help="an external folder the recipe names (paper: sd15, animatediff)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override a recipe entry, e.g. stages.*.args.max_train_steps=2",
    )
    parser.add_argument(
        "--only", default=None, help="comma-separated stages to run (their other dependencies must be done)"
    )
    parser.add_argument(
        "--allow-changed-args",
        action="store_true",
        help="resume unfinished stages even where their arguments differ from their checkpoints' (refused "
        "otherwise); the changes are recorded with the step they apply from in each stage's training.json",
    )
    parser.add_argument("--report-samples", type=int, default=4, help="test sketches in the report (default: 4)")
    parser.add_argument("--no-report", action="store_true", help="stop after assembling the pipeline")


def _inputs(items: list[str]) -> dict[str, str]:
    inputs = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep or not name or not folder:
            raise CLIError(f"--input: expected NAME=FOLDER, got {item!r}")
        inputs[name] = folder
    return inputs


def check_data_folder(data: Path) -> None:
    """--data is a dataset (or one being built: its config.json comes first), an empty folder, or nothing yet;
    a folder of other files is refused before anything is written into it."""
    if not data.is_dir() or (data / "config.json").is_file():
        return
    try:
        entries = sorted(p.name for p in data.iterdir())
    except OSError:
        return  # prepare_output_dir names the fault
    if entries:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise CLIError(
            f"--data: expected a dataset (config.json + manifest.jsonl) or an empty folder to build one in, got "
            f"{str(data)!r} holding {shown}; nothing was written"
        )


def ensure_dataset(recipe, data: Path, workers: int) -> None:
    """Build the recipe's dataset into `data` unless a complete one is there (the builder itself resumes)."""
    from smoke_video.cli.main import main as cli_main

    if (data / "config.json").is_file() and (data / "manifest.jsonl").is_file():
        return
    spec = dict(recipe.dataset)
    argv = [
        "build-dataset",
        "--preset",
        str(spec.pop("preset", "tiny")),
        "--out",
        str(data),
        "--workers",
        str(workers),
    ]
    for key, value in spec.items():
        argv += [f"--{key.replace('_', '-')}", str(value)]
    print(f"building the dataset: smoke-video {' '.join(argv)}")
    code = cli_main(argv)
    if code:
        raise CLIError(f"--data: building the recipe's dataset into {str(data)!r} failed (exit {code})")


def pipeline_stages(recipe) -> set[str]:
    """The stages the assembled pipeline is made of, and everything they depend on (not e.g. a baseline's stage)."""
    wanted, todo = set(), list(recipe.assemble_refs())
    while todo:
        name = todo.pop()
        if name not in wanted:
            wanted.add(name)
            todo.extend(recipe.needs(name))
    return wanted


def run(args: argparse.Namespace) -> int:
    from smoke_video.cli.output_dir import prepare_output_dir
    from smoke_video.train.recipe import RecipeError, check_inputs, load_recipe, read_walls, run_stages

    if args.parallel < 1:
        raise CLIError(f"--parallel: expected an integer >= 1, got {args.parallel}")
    try:
        recipe = load_recipe(args.recipe, args.set)
        inputs = check_inputs(recipe, _inputs(args.input))
    except RecipeError as err:
        raise CLIError(str(err)) from None
    check_data_folder(Path(args.data))
    out = prepare_output_dir(args.out)
    data = prepare_output_dir(args.data, "--data")
    start = time.monotonic()
    ensure_dataset(recipe, data, args.workers)
    try:
        only = [s.strip() for s in args.only.split(",") if s.strip()] if args.only else None
        walls = run_stages(
            recipe,
            data,
            out,
            parallel=args.parallel,
            inputs=inputs,
            only=only,
            allow_changed_args=args.allow_changed_args,
        )
    except RecipeError as err:
        raise CLIError(str(err)) from None
    walls = read_walls(out)  # run_stages recorded each stage's wall as it finished
    if only is not None and not all((out / s / "final").is_dir() for s in pipeline_stages(recipe)):
        print(json.dumps({"recipe": recipe.name, "ran": only, "stages": walls}))
        return 0
    from diffusers.utils import logging as diffusers_logging

    from smoke_video.train.assemble import assemble_pipeline

    diffusers_logging.set_verbosity_error()
    pipeline_dir = assemble_pipeline(recipe, data, out, walls)
    print(f"{pipeline_dir}: SmokeVideoPipeline folder with its model card (README.md)")
    if not args.no_report:
        from smoke_video.train.report import write_report

        report = write_report(recipe, data, out, pipeline_dir, n_samples=args.report_samples)
        print(f"{report / 'report.md'}: metrics, loss curves, test-split samples")
    summary = {"recipe": recipe.name, "wall_seconds_this_run": round(time.monotonic() - start, 1), "stages": walls}
    print(json.dumps(summary))
    return 0
