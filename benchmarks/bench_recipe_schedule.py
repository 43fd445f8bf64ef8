"""The recipe's wall time had its stages run in one go: `run_stages`' schedule replayed with a run folder's walls.

    python benchmarks/bench_recipe_schedule.py --runs runs/cpu [--recipe cpu] [--parallel 2] \
        [--rescale STAGE=FACTOR ...]

Each stage's wall is its own `final/training.json` `wall_seconds` (summed over resumed runs). A run folder whose
stages ran at different times, on different machines or beside other jobs gives an estimate, not a measurement:
`--rescale` divides the named stages' walls by FACTOR (e.g. stages measured on a machine FACTOR times slower).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from smoke_video.train.recipe import RecipeError, load_recipe, replay_schedule


def parse_rescale(items: list[str]) -> dict[str, float]:
    factors = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            factor = float(value)
        except ValueError:
            factor = float("nan")
        if not sep or not name or not factor > 0:
            raise SystemExit(f"--rescale: expected STAGE=FACTOR with FACTOR > 0, got {item!r}")
        factors[name] = factor
    return factors


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", required=True, type=Path, help="the recipe's run folder (smoke-video train --out)")
    p.add_argument("--recipe", default="cpu", help="recipe name or YAML file (default cpu)")
    p.add_argument("--parallel", type=int, default=2, help="stages at once, as `smoke-video train` (default 2)")
    p.add_argument("--rescale", nargs="*", default=[], metavar="STAGE=FACTOR", help="divide these stages' walls")
    args = p.parse_args(argv)
    recipe = load_recipe(args.recipe)
    factors = parse_rescale(args.rescale)
    unknown = sorted(set(factors) - set(recipe.stages))
    if unknown:
        raise SystemExit(f"--rescale: expected stages of {recipe.name!r}, got {unknown}")
    minutes = {}
    for name in recipe.stages:
        record = args.runs / name / "final" / "training.json"
        if not record.is_file():
            raise SystemExit(f"--runs: expected {record} (every stage finished), got none")
        minutes[name] = json.loads(record.read_text())["wall_seconds"] / 60.0 / factors.get(name, 1.0)
    try:
        makespan, spans = replay_schedule(recipe, minutes, args.parallel)
    except RecipeError as err:
        raise SystemExit(str(err)) from None
    print(
        f"Recipe {recipe.name!r}, run folder {args.runs}, {args.parallel} stages at once; rescaled: {factors or 'none'}"
    )
    print("\n| stage | start (min) | end (min) | wall (min) |\n|---|---|---|---|")
    for start, end, name in spans:
        print(f"| {name} | {start:.1f} | {end:.1f} | {end - start:.1f} |")
    print(
        f"\nreplayed wall {makespan:.1f} min ({makespan / 60:.2f} h); single-core sum {sum(minutes.values()):.1f} min"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
