"""`smoke-video generate` end to end: the whole process (import + load + call + write), and where its time goes.

Run: python benchmarks/bench_generate.py [--runs 5] [--example swirl] [--threads 2,1] [--style NAME]
         [--skip-process] [--skip-stages]

1. Whole process: `smoke-video generate --example NAME --out TMP` run `--runs` times as a fresh process (with
   `--threads A,B`, the two alternated run by run); the median wall and the median CPU seconds (user + sys of the child, which contention by other processes inflates
   far less than the wall), and the machine's load average before the runs.
2. Start-up: `python -c "import smoke_video.cli.main"` (what `--help` pays) and the imports `generate` needs
   (torch, the pipeline classes, the text encoder's), each in a fresh process, with and without the console
   script's deferred package inits; the teardown a normal exit would add.
3. In this process, at the first `--threads` (or generate's default): the pipeline's load (`from_pretrained` of the shipped folder, its checks included) and one
   call, broken down by stage (sketch read + letterbox, sketch -> psi, first frame, video, the rest), each stage
   timed by a thin wrapper around its stage pipeline, then the files written as `generate` writes them.
4. With `--style NAME`: what `generate --style NAME` adds, runs without and with it alternated, the median of the
   per-pair differences.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_process(argv: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one fresh process; raises if it fails."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    cpu0, t0 = _child_cpu(), time.perf_counter()
    done = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {done.returncode}): {done.stderr.strip()[-500:]}")
    return wall, cpu


def bench_process(example: str, runs: int, variants: dict[str, list[str]]) -> dict[str, dict[str, Any]]:
    """Each variant's extra `generate` arguments, `runs` whole processes each, the variants alternated (the VM's
    drift hits them alike)."""
    exe = str(Path(sys.executable).with_name("smoke-video"))
    walls: dict[str, list[float]] = {name: [] for name in variants}
    cpus: dict[str, list[float]] = {name: [] for name in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            for j, (name, extra) in enumerate(variants.items()):
                out = f"{tmp}/run{i}_{j}"
                wall, cpu = run_process([exe, "generate", "--example", example, "--out", out, *extra])
                walls[name].append(wall)
                cpus[name].append(cpu)
    return {
        name: {
            "runs": runs,
            "wall_median_s": round(statistics.median(walls[name]), 2),
            "wall_s": [round(w, 2) for w in walls[name]],
            "cpu_median_s": round(statistics.median(cpus[name]), 2),
        }
        for name in variants
    }


def bench_style_cost(example: str, runs: int, style: str) -> dict[str, Any]:
    """What `--style NAME` adds to the whole process: runs without and with it alternated (load drift hits both),
    the median of the per-pair differences."""
    exe = str(Path(sys.executable).with_name("smoke-video"))
    plain, styled = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            base = [exe, "generate", "--example", example]
            plain.append(run_process([*base, "--out", f"{tmp}/plain{i}"])[0])
            styled.append(run_process([*base, "--style", style, "--out", f"{tmp}/styled{i}"])[0])
    return {
        "runs": runs,
        "without_s": [round(w, 2) for w in plain],
        "with_s": [round(w, 2) for w in styled],
        "added_median_s": round(statistics.median(b - a for a, b in zip(plain, styled)), 2),
    }


GENERATES_IMPORTS = (
    "import smoke_video.cli.generate, torch; from transformers import CLIPTextModel, CLIPTokenizer; "
    "from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline"
)
DEFER = "from smoke_video.cli.deferred_inits import defer_package_inits; defer_package_inits(); "
EXIT_NOW = "; from smoke_video.cli.fast_exit import exit_now; exit_now(0)"


def bench_imports(repeats: int = 3) -> dict[str, float]:
    """Fresh processes, the median wall of `repeats`; every case but the teardown's ends with `exit_now`. The cases
    with and without the console script's deferred package inits (`cli/deferred_inits.py`) are alternated."""
    out = {}
    for name, code in {
        "import smoke_video.cli.main": "import smoke_video.cli.main",
        "import torch": "import torch",
    }.items():
        out[name] = round(statistics.median(run_process([sys.executable, "-c", code])[0] for _ in range(repeats)), 2)
    plain, deferred = [], []
    for _ in range(repeats):
        plain.append(run_process([sys.executable, "-c", GENERATES_IMPORTS + EXIT_NOW])[0])
        deferred.append(run_process([sys.executable, "-c", DEFER + GENERATES_IMPORTS + EXIT_NOW])[0])
    out["generate's imports, every package init run"] = round(statistics.median(plain), 2)
    out["generate's imports, as the console script (inits deferred)"] = round(statistics.median(deferred), 2)
    # the interpreter's teardown after those imports: a normal exit vs `exit_now` (cli/fast_exit.py), alternated
    normal, fast = [], []
    for _ in range(repeats):
        normal.append(run_process([sys.executable, "-c", DEFER + GENERATES_IMPORTS])[0])
        fast.append(run_process([sys.executable, "-c", DEFER + GENERATES_IMPORTS + EXIT_NOW])[0])
    out["teardown (generate's imports, normal exit - exit_now)"] = round(
        statistics.median(a - b for a, b in zip(normal, fast)), 2
    )
    return out


class _Timed:
    """A stand-in for a stage pipeline: its calls are timed into `times[label]`, everything else is delegated."""

    def __init__(self, pipe: Any, label: str, times: dict[str, float]):
        self.__dict__.update(_pipe=pipe, _label=label, _times=times)

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self._pipe(*args, **kwargs)
        finally:
            self._times[self._label] = self._times.get(self._label, 0.0) + time.perf_counter() - t0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pipe, name)


def bench_stages(example: str) -> dict[str, float]:
    import torch

    from smoke_video.cli.generate import Job, load_pipeline, publish
    from smoke_video.examples import EXAMPLES, sketch_path
    from smoke_video.pipelines import smoke_video_call as psv

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    pipe = load_pipeline(None)
    times["load (from_pretrained + checks)"] = time.perf_counter() - t0
    pipe.set_progress_bar_config(disable=True)
    labels = {"stream": "sketch -> psi", "first_frame": "first frame", "video": "video"}
    for stage, label in labels.items():
        pipe._stage_pipelines[stage] = _Timed(pipe._stage_pipelines[stage], label, times)

    def timed(function, key: str):
        """`function`, its seconds added to `times[key]`."""

        def run(*args, **kwargs):
            t = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                times[key] = times.get(key, 0.0) + time.perf_counter() - t

        return run

    read, letterbox = psv.decode_images, psv.sketch_tensor
    psv.decode_images = timed(read, "sketch read + letterbox")
    psv.sketch_tensor = timed(letterbox, "sketch read + letterbox")
    try:
        sketch, prompt = str(sketch_path(example)), EXAMPLES[example]["prompt"]
        t0 = time.perf_counter()
        result = pipe(
            sketch,
            prompt,
            num_frames=16,  # steps and guidance: the model's own, as `generate`'s defaults
            generator=torch.Generator().manual_seed(0),
            output_type="np",
        )
        call = time.perf_counter() - t0
    finally:
        psv.decode_images, psv.sketch_tensor = read, letterbox
    staged = sum(v for k, v in times.items() if not k.startswith("load"))
    times["pipeline call (total)"] = call
    times["rest of the call (checks, postprocess)"] = call - staged
    with tempfile.TemporaryDirectory() as tmp:
        job = Job("video", sketch, prompt, None, None, Path(tmp))
        t0 = time.perf_counter()
        publish(job, result, {"example": example}, 8)
        times["write (mp4 + files)"] = time.perf_counter() - t0
    return {k: round(v, 2) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--example", default="swirl")
    parser.add_argument(
        "--threads",
        default="",
        help="comma-separated --threads values to time the process with, alternated run by run (default: generate's "
        "own); the first is the stages' thread count",
    )
    parser.add_argument("--style", default=None, help="also time what `--style NAME` adds (alternated pairs)")
    parser.add_argument("--skip-process", action="store_true")
    parser.add_argument("--skip-stages", action="store_true")
    args = parser.parse_args()
    report: dict[str, Any] = {
        "machine": f"{os.cpu_count()} cores",
        "load_average_before": [round(x, 2) for x in os.getloadavg()],
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    if not args.skip_process:
        variants = {}
        for threads in [t for t in args.threads.split(",") if t] or [None]:
            extra = [] if threads is None else ["--threads", threads]
            variants[" ".join(["generate --example", args.example, *extra])] = extra
        report.update(bench_process(args.example, args.runs, variants))
        report["imports (fresh process, median of 3, wall s)"] = bench_imports()
    if args.style:
        report[f"generate --example {args.example} --style {args.style} - without"] = bench_style_cost(
            args.example, args.runs, args.style
        )
    if not args.skip_stages:
        from smoke_video.threads import set_torch_threads

        threads = int(next((t for t in args.threads.split(",") if t), 1))  # as `generate` runs (its default: 1)
        set_torch_threads(threads)
        report[f"stages (this process, {threads} torch thread(s), s)"] = bench_stages(args.example)
    report["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
