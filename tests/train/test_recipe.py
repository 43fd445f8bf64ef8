"""The recipe runner: parsing errors name the key, dependency order, parallel runs, resume, failures, child death."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from smoke_video.train.recipe import (
    RecipeError,
    available_recipes,
    check_inputs,
    load_recipe,
    parse_recipe,
    read_walls,
    record_walls,
    replay_schedule,
    run_stages,
    stage_command,
)


# A stand-in for a stage script: logs start/end times, sleeps, optionally fails, then publishes final/.
FAKE_SCRIPT = textwrap.dedent(
    """
    import json, os, sys, time
    from pathlib import Path
    argv = sys.argv[2:]
    args = dict(zip(argv[::2], argv[1::2]))
    out = Path(args["--output_dir"])
    out.mkdir(parents=True, exist_ok=True)
    with open(out.parent / "events.jsonl", "a") as f:
        f.write(json.dumps({"stage": out.name, "event": "start", "t": time.time(), "args": args}) + "\\n")
    time.sleep(float(args.get("--sleep", "0.2")))
    if args.get("--fail") == "1":
        print("boom: this stage failed on purpose")
        sys.exit(3)
    (out / "final").mkdir()
    with open(out.parent / "events.jsonl", "a") as f:
        f.write(json.dumps({"stage": out.name, "event": "end", "t": time.time()}) + "\\n")
    """
)


def _recipe(tmp_path: Path, stages: dict, **extra):
    script = tmp_path / "fake_stage.py"
    script.write_text(FAKE_SCRIPT)
    raw = {
        "name": "t",
        "model_preset": "tiny",
        "launcher": [sys.executable, str(script)],
        "stages": stages,
        "assemble": {"video": "{" + list(stages)[-1] + "}"},
        **extra,
    }
    return parse_recipe(raw)


def _events(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]


def test_shipped_recipes_parse_and_order():
    assert {"cpu", "paper"} <= set(available_recipes())
    cpu = load_recipe("cpu")
    order = cpu.order()
    for name in cpu.stages:
        for dep in cpu.needs(name):
            assert order.index(dep) < order.index(name)
    assert set(cpu.assemble) == {
        "stream",
        "first_frame",
        "video",
        "style_base",
        "style_decoder",
        "style_inkwash",
        "style_pencil",
    }
    assert [cpu.stages[s].script for s in ("style_inkwash", "style_pencil")] == ["train_style_lora"] * 2
    paper = load_recipe("paper")
    assert set(paper.inputs) == {"sd15", "animatediff"}


@pytest.mark.parametrize(
    "raw, match",
    [
        ([], "expected a mapping"),
        ({"name": "x", "model_preset": "tiny", "assemble": {}}, "'stages' entry"),
        (
            {"name": "x", "model_preset": "tiny", "stages": {"a": {"script": "s"}}, "assemble": {}, "bogus": 1},
            "unknown",
        ),
        ({"name": "x", "model_preset": "tiny", "stages": {"a": {"args": {}}}, "assemble": {}}, "stages.a"),
        (
            {
                "name": "x",
                "model_preset": "tiny",
                "stages": {"a": {"script": "s", "args": {"v": "{b}"}}},
                "assemble": {},
            },
            "unknown \\['b'\\]",
        ),
        (
            {
                "name": "x",
                "model_preset": "tiny",
                "stages": {"a": {"script": "s", "args": {"v": "{b}"}}, "b": {"script": "s", "args": {"v": "{a}"}}},
                "assemble": {},
            },
            "cycle",
        ),
        (
            {"name": "x", "model_preset": "tiny", "stages": {"a": {"script": "s"}}, "assemble": {"video": "{zz}"}},
            "assemble.video",
        ),
    ],
)
def test_bad_recipes_name_the_key(raw, match):
    with pytest.raises(RecipeError, match=match):
        parse_recipe(raw)


def test_set_overrides_and_unknown_recipe(tmp_path):
    recipe = load_recipe("cpu", ["stages.*.args.max_train_steps=2", "common.threads=3"])
    assert all(spec.args["max_train_steps"] == 2 for spec in recipe.stages.values())
    assert recipe.common["threads"] == 3 and "# --set common.threads=3" in recipe.source
    with pytest.raises(RecipeError, match="expected one of"):
        load_recipe("no-such-recipe")
    bad = tmp_path / "bad.yaml"
    bad.write_text("stages: [unclosed")
    with pytest.raises(RecipeError, match="valid YAML"):
        load_recipe(bad)
    with pytest.raises(RecipeError, match="KEY.PATH=VALUE"):
        load_recipe("cpu", ["no-equals-sign"])


def test_stage_command_resolves_references(tmp_path):
    recipe = load_recipe("cpu")
    cmd = stage_command(recipe, "ldm_stream", tmp_path / "data", tmp_path / "run", python="py")
    args = dict(zip(cmd[3::2], cmd[4::2]))
    assert cmd[:3] == ["py", "-m", "smoke_video.train.train_stream_ldm"]
    assert args["--vae"] == str(tmp_path / "run" / "ae_psi" / "final")
    assert args["--cond_vae"] == str(tmp_path / "run" / "ae_sketch" / "final")
    assert args["--data"] == str(tmp_path / "data") and args["--model_preset"] == "cpu"
    assert args["--resume_from_checkpoint"] == "latest" and args["--output_dir"] == str(
        tmp_path / "run" / "ldm_stream"
    )


def test_inputs_are_checked(tmp_path):
    paper = load_recipe("paper")
    with pytest.raises(RecipeError, match="sd15"):
        check_inputs(paper, {})
    with pytest.raises(RecipeError, match="existing folders"):
        check_inputs(paper, {"sd15": tmp_path / "nope", "animatediff": tmp_path})
    with pytest.raises(RecipeError, match="unknown"):
        check_inputs(paper, {"sd15": tmp_path, "animatediff": tmp_path, "extra": tmp_path})
    paths = check_inputs(paper, {"sd15": tmp_path, "animatediff": tmp_path})
    cmd = stage_command(paper, "video", tmp_path / "d", tmp_path / "r", inputs=paths)
    assert str(tmp_path) in cmd


def test_runs_in_dependency_order_two_at_a_time_and_resumes(tmp_path):
    stages = {
        "a": {"script": "x", "args": {"sleep": 0.6}},
        "b": {"script": "x", "args": {"sleep": 0.6}},
        "c": {"script": "x", "args": {"sleep": 0.1, "from_a": "{a}", "from_b": "{b}"}},
    }
    recipe = _recipe(tmp_path, stages)
    out = tmp_path / "run"
    walls = run_stages(recipe, tmp_path, out, parallel=2, poll_seconds=0.05, log=lambda s: None)
    assert set(walls) == {"a", "b", "c"}
    ev = {(e["stage"], e["event"]): e["t"] for e in _events(out)}
    assert ev[("b", "start")] < ev[("a", "end")]  # a and b ran at the same time
    assert ev[("c", "start")] >= max(ev[("a", "end")], ev[("b", "end")])  # c waited for both
    start_c = [e for e in _events(out) if e["stage"] == "c" and e["event"] == "start"][0]
    assert start_c["args"]["--from_a"] == str(out / "a" / "final")
    # resume: everything done -> nothing runs again
    assert run_stages(recipe, tmp_path, out, parallel=2, poll_seconds=0.05, log=lambda s: None) == {}
    assert read_walls(out) == {k: round(v, 1) for k, v in walls.items()}  # recorded as each stage finished
    assert record_walls(out, {}) == read_walls(out) and (out / "walls.json").is_file()


def test_a_failed_stage_stops_its_dependants_and_names_its_log(tmp_path):
    stages = {
        "a": {"script": "x", "args": {"fail": 1}},
        "b": {"script": "x", "args": {"after": "{a}"}},
    }
    recipe = _recipe(tmp_path, stages)
    out = tmp_path / "run"
    with pytest.raises(RecipeError, match="a: boom"):
        run_stages(recipe, tmp_path, out, parallel=2, poll_seconds=0.05, log=lambda s: None)
    assert not (out / "b").exists()


def test_stage_processes_die_with_the_runner(tmp_path):
    stages = {"slow": {"script": "x", "args": {"sleep": 60}}}
    recipe_file = tmp_path / "r.yaml"
    script = tmp_path / "fake_stage.py"
    script.write_text(FAKE_SCRIPT)
    recipe_file.write_text(
        json.dumps(
            {
                "name": "t",
                "model_preset": "tiny",
                "launcher": [sys.executable, str(script)],
                "stages": stages,
                "assemble": {"video": "{slow}"},
            }
        )
    )
    code = (
        "import sys; from pathlib import Path; from smoke_video.train.recipe import load_recipe, run_stages; "
        f"run_stages(load_recipe({str(recipe_file)!r}), Path({str(tmp_path)!r}), Path({str(tmp_path / 'run')!r}), poll_seconds=0.05)"
    )
    runner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    events = tmp_path / "run" / "events.jsonl"
    deadline = time.time() + 60
    while not events.is_file() and time.time() < deadline:
        time.sleep(0.05)
    assert events.is_file()
    children = subprocess.run(["pgrep", "-P", str(runner.pid)], capture_output=True, text=True).stdout.split()
    assert children
    runner.send_signal(signal.SIGKILL)
    runner.wait()
    deadline = time.time() + 10
    alive = children
    while alive and time.time() < deadline:
        alive = [
            pid
            for pid in children
            if os.path.exists(f"/proc/{pid}") and "Z" not in Path(f"/proc/{pid}/stat").read_text().split()[2]
        ]
        time.sleep(0.05)
    assert not alive, "stage processes outlived the killed runner"


def test_only_runs_the_selection_and_needs_its_dependencies_done(tmp_path):
    stages = {"a": {"script": "x", "args": {}}, "b": {"script": "x", "args": {"after": "{a}"}}}
    recipe = _recipe(tmp_path, stages)
    out = tmp_path / "run"
    with pytest.raises(RecipeError, match="unfinished \\['a'\\]"):
        run_stages(recipe, tmp_path, out, only=["b"], log=lambda s: None)
    with pytest.raises(RecipeError, match="unknown"):
        run_stages(recipe, tmp_path, out, only=["zz"], log=lambda s: None)
    assert set(run_stages(recipe, tmp_path, out, only=["a"], poll_seconds=0.05, log=lambda s: None)) == {"a"}
    assert not (out / "b").exists()
    assert set(run_stages(recipe, tmp_path, out, only=["b"], poll_seconds=0.05, log=lambda s: None)) == {"b"}


def test_a_retrained_stage_gets_its_own_wall_and_a_resumed_one_its_sum(tmp_path):
    """A stage whose folder was removed starts afresh: walls.json forgets the old run's seconds; a stage resumed from a
    checkpoint adds this run's seconds to what it had."""
    recipe = _recipe(
        tmp_path, {"a": {"script": "x", "args": {"sleep": 0.1}}, "b": {"script": "x", "args": {"sleep": 0.1}}}
    )
    out = tmp_path / "run"
    (out / "b" / "checkpoint-5").mkdir(parents=True)  # b was interrupted after a checkpoint; a starts from nothing
    (out / "walls.json").write_text(json.dumps({"a": 1000.0, "b": 100.0, "gone": 7.0}))
    run_stages(recipe, tmp_path, out, parallel=2, poll_seconds=0.05, log=lambda s: None)
    walls = read_walls(out)
    assert walls["a"] < 60.0  # this run's seconds only
    assert 100.0 < walls["b"] < 160.0  # the interrupted run's 100 s plus this run's
    assert walls["gone"] == 7.0  # stages that did not run keep their entry


def test_a_finished_stage_keeps_its_wall_when_the_runner_is_stopped_later(tmp_path):
    """The runner killed (here: a later stage failing) after a stage finished: walls.json already has that stage."""
    stages = {"a": {"script": "x", "args": {"sleep": 0.1}}, "b": {"script": "x", "args": {"after": "{a}", "fail": 1}}}
    out = tmp_path / "run"
    with pytest.raises(RecipeError):
        run_stages(_recipe(tmp_path, stages), tmp_path, out, parallel=1, poll_seconds=0.05, log=lambda s: None)
    assert set(read_walls(out)) == {"a"} and read_walls(out)["a"] > 0


def test_replay_schedule_starts_stages_as_the_runner_does(tmp_path):
    """Two at once, the longest remaining chain first: a (10) -> c (5) waits for a; b (3) and d (4) fill the other
    core. The replay is the runner's order (`Recipe.ready`), so its makespan is the recipe's wall in one go."""
    stages = {
        "a": {"script": "x", "cost": 10, "args": {}},
        "b": {"script": "x", "cost": 3, "args": {}},
        "d": {"script": "x", "cost": 4, "args": {}},
        "c": {"script": "x", "cost": 5, "args": {"after": "{a}"}},
    }
    recipe = _recipe(tmp_path, stages)
    makespan, spans = replay_schedule(recipe, {"a": 10.0, "b": 3.0, "c": 5.0, "d": 4.0})
    assert makespan == 15.0  # a 0-10 then c 10-15 on one core; d 0-4 then b 4-7 on the other
    assert spans == [(0.0, 10.0, "a"), (0.0, 4.0, "d"), (4.0, 7.0, "b"), (10.0, 15.0, "c")]
    assert replay_schedule(recipe, {"a": 10.0, "b": 3.0, "c": 5.0, "d": 4.0}, parallel=1)[0] == 22.0
    with pytest.raises(RecipeError, match="missing \\['d'\\]"):
        replay_schedule(recipe, {"a": 1.0, "b": 1.0, "c": 1.0})
    with pytest.raises(RecipeError, match="parallel: expected an integer >= 1"):
        replay_schedule(recipe, {"a": 1.0, "b": 1.0, "c": 1.0, "d": 1.0}, parallel=0)


def test_recipe_schedule_benchmark_reads_the_run_folder(tmp_path, capsys):
    import importlib.util

    path = Path(__file__).parents[2] / "benchmarks" / "bench_recipe_schedule.py"
    spec = importlib.util.spec_from_file_location("bench_recipe_schedule", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    recipe = tmp_path / "r.yaml"
    recipe.write_text(
        "name: r\nmodel_preset: tiny\nstages:\n  a: {script: train_autoencoder, cost: 2, args: {}}\n"
        "  b: {script: train_autoencoder, cost: 1, args: {x: '{a}'}}\nassemble: {video: '{b}'}\n"
    )
    runs = tmp_path / "runs"
    for name, seconds in (("a", 600.0), ("b", 300.0)):
        (runs / name / "final").mkdir(parents=True)
        (runs / name / "final" / "training.json").write_text(json.dumps({"wall_seconds": seconds}))
    assert bench.main(["--runs", str(runs), "--recipe", str(recipe), "--rescale", "b=2"]) == 0
    printed = capsys.readouterr().out
    assert "replayed wall 12.5 min" in printed and "| b | 10.0 | 12.5 | 2.5 |" in printed
    with pytest.raises(SystemExit, match="--rescale: expected STAGE=FACTOR"):
        bench.main(["--runs", str(runs), "--recipe", str(recipe), "--rescale", "b=0"])
    (runs / "b" / "final" / "training.json").unlink()
    with pytest.raises(SystemExit, match="every stage finished"):
        bench.main(["--runs", str(runs), "--recipe", str(recipe)])
