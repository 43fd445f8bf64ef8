"""Training recipes: a YAML list of stage runs (one `train_*.py` script each) run in dependency order.

A recipe (`train/recipes/<name>.yaml`, or any YAML path) names the dataset it needs, the model preset, the stages
and how their final folders assemble into one `SmokeVideoPipeline`:

    name: cpu
    dataset: {preset: cpu}               # `build-dataset` config used when --data holds no dataset yet
    model_preset: cpu                    # architecture of every stage (pipelines/presets.py)
    common: {threads: 1, seed: 0}        # arguments given to every stage
    stages:
      ae_psi: {script: train_autoencoder, cost: 4, args: {target: psi, max_train_steps: 1500}}
      ldm_stream: {script: train_stream_ldm, cost: 20, args: {vae: "{ae_psi}", cond_vae: "{ae_sketch}"}}
      ...
    assemble: {stream: "{ldm_stream}", first_frame: "{ldm_first_frame}", video: "{motion_control}"}

A value `"{stage}"` is that stage's `final/` folder and makes it a dependency; `"{data}"` is the dataset root.
Stages whose dependencies are done run in parallel, up to `--parallel` processes (one per core: the models are
so small that per-call overhead dominates, so one single-threaded process per core beats two threads in one),
longest remaining chain first (`cost` = expected minutes). A stage is done when its `final/` exists (each script
writes it atomically, last); an unfinished stage is restarted with `--resume_from_checkpoint latest`, so a killed
recipe resumes at stage and at checkpoint level. Child processes die with the runner (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from smoke_video.atomic import atomic_write_text


RECIPES_PACKAGE = "smoke_video.train.recipes"
_REF = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")
_PR_SET_PDEATHSIG = 1


class RecipeError(ValueError):
    """A bad recipe file or a failed stage; the message names the recipe key or the stage and its log."""


@dataclass(frozen=True)
class StageSpec:
    """One stage run: `python -m smoke_video.train.<script> --<key> <value> ...`."""

    name: str
    script: str  # module under smoke_video.train, e.g. "train_autoencoder"
    args: dict[str, Any] = field(default_factory=dict)  # script arguments; "{stage}" / "{data}" references allowed
    cost: float = 1.0  # expected minutes on the recipe's machine (only orders the schedule)

    @property
    def refs(self) -> tuple[str, ...]:
        """Names this stage's arguments reference: other stages' final folders and the recipe's inputs."""
        found = []
        for value in self.args.values():
            for ref in _REF.findall(value) if isinstance(value, str) else ():
                if ref != "data" and ref not in found:
                    found.append(ref)
        return tuple(found)


@dataclass(frozen=True)
class Recipe:
    """A parsed recipe file (see the module docstring)."""

    name: str
    description: str
    dataset: dict[str, Any]
    model_preset: str
    common: dict[str, Any]
    stages: dict[str, StageSpec]
    assemble: dict[str, str]
    inputs: dict[str, str] = field(default_factory=dict)  # external folders "{name}" refers to -> what they are
    launcher: tuple[str, ...] = ()  # prefix before the script (default: this Python, `-m`)
    source: str = ""  # the YAML text, kept for the model card

    def assemble_refs(self) -> tuple[str, ...]:
        """The stages whose final folders assemble into the pipeline."""
        return tuple(dict.fromkeys(r for v in self.assemble.values() for r in _REF.findall(v)))

    def needs(self, name: str) -> tuple[str, ...]:
        """The stages stage `name` depends on."""
        return tuple(r for r in self.stages[name].refs if r in self.stages)

    def order(self) -> list[str]:
        """Stage names in a dependency-respecting order (file order among independent stages)."""
        done: list[str] = []
        pending = list(self.stages)
        while pending:
            ready = [s for s in pending if all(d in done for d in self.needs(s))]
            if not ready:
                raise RecipeError(
                    f"recipe {self.name!r} stages: expected no dependency cycle, got one among {pending}"
                )
            done.append(ready[0])
            pending.remove(ready[0])
        return done

    def chain_cost(self, name: str) -> float:
        """Cost of `name` plus its most expensive chain of dependants (the critical-path priority)."""
        dependants = [s for s in self.stages if name in self.needs(s)]
        return self.stages[name].cost + max((self.chain_cost(d) for d in dependants), default=0.0)

    def ready(self, pending: list[str], is_finished: Callable[[str], bool]) -> list[str]:
        """The pending stages whose dependencies have finished, in the order the runner starts them: the longest
        remaining chain (by `cost`) first."""
        ready = [s for s in pending if all(is_finished(d) for d in self.needs(s))]
        ready.sort(key=self.chain_cost, reverse=True)
        return ready


def replay_schedule(
    recipe: Recipe, minutes: dict[str, float], parallel: int = 2
) -> tuple[float, list[tuple[float, float, str]]]:
    """`run_stages`' schedule replayed with given stage walls (e.g. the ones a run folder records): the recipe's
    wall time had every stage run in one go, `(makespan, [(start, end, stage)])` in the walls' unit."""
    if parallel < 1:
        raise RecipeError(f"parallel: expected an integer >= 1, got {parallel}")
    missing = [s for s in recipe.stages if s not in minutes]
    if missing:
        raise RecipeError(f"replay_schedule: expected a wall for every stage of {recipe.name!r}, missing {missing}")
    pending, finished, running, spans, now = list(recipe.stages), set(), [], [], 0.0
    while pending or running:
        for name in recipe.ready(pending, finished.__contains__)[: parallel - len(running)]:
            pending.remove(name)
            running.append((now + minutes[name], name))
            spans.append((now, now + minutes[name], name))
        if not running:
            raise RecipeError(f"recipe {recipe.name!r}: stages {pending} wait on stages that cannot run")
        running.sort()
        now, name = running.pop(0)
        finished.add(name)
    return now, spans


def available_recipes() -> list[str]:
    """Names of the recipes shipped in `train/recipes/`."""
    return sorted(p.name[:-5] for p in resources.files(RECIPES_PACKAGE).iterdir() if p.name.endswith(".yaml"))


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """`KEY.PATH=VALUE` overrides (VALUE parsed as YAML); `stages.*.args.x=V` sets `x` in every stage."""
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise RecipeError(f"--set: expected KEY.PATH=VALUE, got {item!r}")
        value = yaml.safe_load(text)
        parts = key.split(".")
        targets = [raw]
        for part in parts[:-1]:
            nxt = []
            for node in targets:
                if not isinstance(node, dict):
                    raise RecipeError(f"--set {item!r}: expected a mapping at {part!r}, got {type(node).__name__}")
                if part == "*":
                    nxt.extend(node.values())
                else:
                    nxt.append(node.setdefault(part, {}))
            targets = nxt
        for node in targets:
            if not isinstance(node, dict):
                raise RecipeError(
                    f"--set {item!r}: expected a mapping before {parts[-1]!r}, got {type(node).__name__}"
                )
            node[parts[-1]] = value
    return raw


def load_recipe(name_or_path: str | os.PathLike, overrides: list[str] | None = None) -> Recipe:
    """A shipped recipe by name (`cpu`, `paper`, `micro`) or a YAML file, with `--set` overrides applied."""
    spec = os.fspath(name_or_path)
    if spec in available_recipes():
        text = resources.files(RECIPES_PACKAGE).joinpath(f"{spec}.yaml").read_text(encoding="utf-8")
    elif Path(spec).is_file():
        text = Path(spec).read_text(encoding="utf-8")
    else:
        raise RecipeError(f"recipe: expected one of {available_recipes()} or a YAML file, got {spec!r}")
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise RecipeError(
            f"recipe {spec!r}: expected valid YAML, got a parse error ({err})".replace("\n", " ")
        ) from None
    if overrides:
        if not isinstance(raw, dict):
            raise RecipeError(f"recipe {spec!r}: expected a mapping, got {type(raw).__name__}")
        raw = apply_overrides(raw, overrides)
        text += "".join(f"# --set {item}\n" for item in overrides)
    return parse_recipe(raw, text)


def parse_recipe(raw: Any, source: str = "") -> Recipe:
    """Validate a recipe mapping; every error names the key."""
    if not isinstance(raw, dict):
        raise RecipeError(f"recipe: expected a mapping, got {type(raw).__name__}")
    allowed = {"name", "description", "dataset", "model_preset", "common", "stages", "assemble", "inputs", "launcher"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise RecipeError(f"recipe: expected keys from {sorted(allowed)}, got unknown {unknown}")
    for key in ("name", "model_preset", "stages", "assemble"):
        if key not in raw:
            raise RecipeError(f"recipe: expected a {key!r} entry, got none")
    stages: dict[str, StageSpec] = {}
    if not isinstance(raw["stages"], dict) or not raw["stages"]:
        raise RecipeError(f"recipe stages: expected a non-empty mapping, got {raw['stages']!r}")
    for name, entry in raw["stages"].items():
        if not isinstance(entry, dict) or "script" not in entry:
            raise RecipeError(f"recipe stages.{name}: expected a mapping with a 'script', got {entry!r}")
        extra = sorted(set(entry) - {"script", "args", "cost"})
        if extra:
            raise RecipeError(f"recipe stages.{name}: expected keys script/args/cost, got unknown {extra}")
        args = entry.get("args") or {}
        if not isinstance(args, dict):
            raise RecipeError(f"recipe stages.{name}.args: expected a mapping, got {type(args).__name__}")
        stages[name] = StageSpec(name, str(entry["script"]), dict(args), float(entry.get("cost", 1.0)))
    inputs = raw.get("inputs") or {}
    if not isinstance(inputs, dict):
        raise RecipeError(f"recipe inputs: expected a mapping name -> description, got {inputs!r}")
    for spec in stages.values():
        missing = [d for d in spec.refs if d not in stages and d not in inputs]
        if missing:
            raise RecipeError(f"recipe stages.{spec.name}.args: expected references to stages, got unknown {missing}")
    assemble = raw["assemble"]
    if not isinstance(assemble, dict):
        raise RecipeError(f"recipe assemble: expected a mapping stage -> '{{stage}}', got {assemble!r}")
    for key, value in assemble.items():
        refs = _REF.findall(str(value))
        if len(refs) != 1 or refs[0] not in stages:
            raise RecipeError(f"recipe assemble.{key}: expected '{{stage}}' of one of {list(stages)}, got {value!r}")
    launcher = raw.get("launcher") or ()
    recipe = Recipe(
        name=str(raw["name"]),
        description=str(raw.get("description", "")).strip(),
        dataset=dict(raw.get("dataset") or {}),
        model_preset=str(raw["model_preset"]),
        common=dict(raw.get("common") or {}),
        stages=stages,
        assemble={k: str(v) for k, v in assemble.items()},
        inputs={str(k): str(v) for k, v in inputs.items()},
        launcher=tuple(str(x) for x in launcher),
        source=source,
    )
    recipe.order()  # rejects cycles
    return recipe


def _resolve(value: Any, paths: dict[str, Path]) -> Any:
    if not isinstance(value, str):
        return value
    return _REF.sub(lambda m: str(paths[m.group(1)]), value)


def check_inputs(recipe: Recipe, inputs: dict[str, str | os.PathLike]) -> dict[str, Path]:
    """The recipe's external folders, each given and existing; errors name the missing ones and what they are."""
    missing = [f"{k} ({v})" for k, v in recipe.inputs.items() if k not in inputs]
    if missing:
        raise RecipeError(f"recipe {recipe.name!r}: expected --input NAME=FOLDER for {missing}, got none")
    unknown = sorted(set(inputs) - set(recipe.inputs))
    if unknown:
        raise RecipeError(f"--input: expected names from {sorted(recipe.inputs)}, got unknown {unknown}")
    paths = {k: Path(v) for k, v in inputs.items()}
    absent = [f"{k}={v}" for k, v in paths.items() if not v.is_dir()]
    if absent:
        raise RecipeError(f"--input: expected existing folders, got {absent}")
    return paths


def stage_command(
    recipe: Recipe,
    name: str,
    data: Path,
    out: Path,
    python: str = sys.executable,
    inputs: dict[str, Path] | None = None,
    allow_changed_args: bool = False,
) -> list[str]:
    """The command line that runs (or resumes) stage `name` into `out/name` (`allow_changed_args`: resume a stage
    whose arguments have changed since its checkpoint, see `train.args.check_resumed_args`)."""
    spec = recipe.stages[name]
    data, out = Path(data).resolve(), Path(out).resolve()  # the stage runs in its own folder (see run_stages)
    inputs = {k: Path(v).resolve() for k, v in (inputs or {}).items()}
    paths = {s: out / s / "final" for s in recipe.stages} | inputs | {"data": data}
    args = {"data": str(data), "model_preset": recipe.model_preset, **recipe.common, **spec.args}
    args |= {"output_dir": str(out / name), "resume_from_checkpoint": "latest"}
    if allow_changed_args:
        args["allow_changed_args"] = True
    prefix = list(recipe.launcher) if recipe.launcher else [python, "-m"]
    cmd = [*prefix, f"smoke_video.train.{spec.script}"]
    for key, value in args.items():
        value = _resolve(value, paths)
        if value is None or value is False:
            continue
        cmd.append(f"--{key}")
        if isinstance(value, (list, tuple)):
            cmd.extend(str(_resolve(v, paths)) for v in value)  # an nargs="+" option
        elif value is not True:
            cmd.append(str(value))
    return cmd


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def is_done(out: Path, name: str) -> bool:
    """A stage is done when its script has published `final/`."""
    return (out / name / "final").is_dir()


_PROGRESS = re.compile(r"\d+%\||\d+/\d+ \[|it/s\]|s/it\]")  # a tqdm progress bar's line


def failure_reason(log: str) -> str:
    """The line of a failed stage's log that says why: the last traceback's last line (the exception), else the last
    line that is not a progress bar; never a progress bar, which a carriage return leaves last in a log."""
    lines = [line.strip() for line in log.replace("\r", "\n").splitlines()]
    lines = [line for line in lines if line and not _PROGRESS.search(line)]
    if not lines:
        return "(empty log)"
    start = max(
        (i for i, line in enumerate(lines) if line.startswith("Traceback (most recent call last)")), default=-1
    )
    if start >= 0:
        after = [line for line in lines[start + 1 :] if not line.startswith(("File ", "^", "~"))]
        exceptions = [line for line in after if re.match(r"^[\w.]+(Error|Exception|Interrupt|Exit)\b", line)]
        if exceptions:
            return exceptions[-1]
    return lines[-1]


def run_stages(
    recipe: Recipe,
    data: Path,
    out: Path,
    parallel: int = 2,
    python: str = sys.executable,
    log: Callable[[str], None] = print,
    poll_seconds: float = 1.0,
    inputs: dict[str, Path] | None = None,
    only: list[str] | None = None,
    allow_changed_args: bool = False,
) -> dict[str, float]:
    """Run every unfinished stage (dependencies first, up to `parallel` at once); return wall seconds per stage run.

    Each stage's wall goes into `out/walls.json` as the stage finishes (`record_walls`); `read_walls` gives the totals.

    `only` restricts the run to some stages; their dependencies outside `only` must be done already.
    """
    if parallel < 1:
        raise RecipeError(f"parallel: expected an integer >= 1, got {parallel}")
    selected = list(recipe.stages) if only is None else list(only)
    unknown = [s for s in selected if s not in recipe.stages]
    if unknown:
        raise RecipeError(f"only: expected stages from {list(recipe.stages)}, got unknown {unknown}")
    blocked = sorted({d for s in selected for d in recipe.needs(s) if d not in selected and not is_done(out, d)})
    if blocked:
        raise RecipeError(
            f"only: expected the dependencies outside the selection to be done, got unfinished {blocked}"
        )
    out.mkdir(parents=True, exist_ok=True)
    pending = [s for s in recipe.order() if s in selected and not is_done(out, s)]
    for name in selected:
        if name not in pending:
            log(f"[{name}] done (final/ exists): skipped")
    running: dict[str, tuple[subprocess.Popen, float, Any]] = {}
    walls: dict[str, float] = {}
    failed: list[str] = []
    try:
        while pending or running:
            for name, (proc, start, handle) in list(running.items()):
                if proc.poll() is None:
                    continue
                handle.close()
                del running[name]
                walls[name] = time.monotonic() - start
                if proc.returncode != 0 or not is_done(out, name):
                    failed.append(name)
                    log(
                        f"[{name}] FAILED (exit {proc.returncode}) after {walls[name]:.0f} s: see {out / name / 'run.log'}"
                    )
                else:
                    record_walls(out, {name: walls[name]})  # now, so a later kill of the runner keeps it
                    log(f"[{name}] finished in {walls[name]:.0f} s")
            if failed and not running:
                break
            ready = [] if failed else recipe.ready(pending, lambda d: is_done(out, d))
            for name in ready[: max(0, parallel - len(running))]:
                pending.remove(name)
                if not any((out / name).glob("checkpoint-*")):  # a fresh start: an old wall is not this run's
                    forget_wall(out, name)
                cmd = stage_command(recipe, name, data, out, python, inputs, allow_changed_args)
                (out / name).mkdir(parents=True, exist_ok=True)
                handle = open(out / name / "run.log", "ab")
                handle.write(f"\n$ {' '.join(cmd)}\n".encode())
                handle.flush()
                threads = str(recipe.common.get("threads", 1))
                env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
                # cwd = the stage's folder: `python -m` puts the cwd first on sys.path, and a checkout's own
                # smoke_video/ folder there would shadow the installed package's mapping
                proc = subprocess.Popen(
                    cmd,
                    stdout=handle,
                    stderr=subprocess.STDOUT,
                    env=env,
                    preexec_fn=_die_with_parent,
                    cwd=out / name,
                )
                running[name] = (proc, time.monotonic(), handle)
                log(f"[{name}] started: {' '.join(cmd)}")
            if not ready and not running and pending:
                raise RecipeError(f"recipe {recipe.name!r}: stages {pending} wait on stages that did not finish")
            time.sleep(poll_seconds)
    finally:
        for proc, _, handle in running.values():
            proc.terminate()
            proc.wait()
            handle.close()
    if failed:
        tails = []
        for name in failed:
            tails.append(f"{name}: {failure_reason((out / name / 'run.log').read_text(errors='replace'))}")
        raise RecipeError(f"recipe {recipe.name!r}: stage(s) failed: " + "; ".join(tails))
    return walls


def read_walls(out: Path) -> dict[str, float]:
    """Wall seconds per stage of the run folder `out` (`walls.json`; summed over resumed runs), {} before any."""
    path = out / "walls.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def forget_wall(out: Path, name: str) -> None:
    """Drop stage `name` from `out/walls.json`: it starts again from nothing (its folder was removed to retrain it),
    so the wall of the run that made the old folder must not be added to the new one's."""
    total = read_walls(out)
    if total.pop(name, None) is not None:
        atomic_write_text(out / "walls.json", json.dumps(total, indent=1, sort_keys=True) + "\n")


def record_walls(out: Path, walls: dict[str, float]) -> dict[str, float]:
    """Add this run's wall seconds per stage to `out/walls.json` (summed over resumed runs; a stage that started
    from no checkpoint was dropped from it first, `forget_wall`)."""
    path = out / "walls.json"
    total = read_walls(out)
    for name, seconds in walls.items():
        total[name] = round(total.get(name, 0.0) + seconds, 1)
    atomic_write_text(path, json.dumps(total, indent=1, sort_keys=True) + "\n")
    return total
