"""`smoke-video simulate` and `smoke-video build-dataset` end to end, and their bad-argument errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from smoke_video.cli.main import main


SMALL = ["--size=16", "--n-scenes=2", "--n-frames=10", "--clip-start=2", "--clip-end=8", "--sample-frames=3"]
SMALL += ["--pairs-per-scene=2", "--quiet"]


def test_simulate_writes_preview_and_fields(tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "preview"
    assert main(["simulate", "--size=16", "--frames=6", "--seed=1", f"--out={out}", "--quiet"]) == 0
    frames = iio.imread(out / "preview.mp4")
    assert frames.shape == (6, 16, 48, 3)  # smoke | psi | sketch
    with np.load(out / "fields.npz") as z:
        keys = ("density", "u", "v", "psi", "sketch", "masked_sketch")
        assert {k: z[k].shape for k in keys} == dict.fromkeys(keys, (6, 16, 16))
        assert z["rgb"].shape == (6, 16, 16, 3) and z["rgb"].dtype == np.uint8
        psi_panel = frames[-1, :, 16:32].astype(float)
        assert psi_panel.std() > 1.0  # the psi colormap is not blank
    meta = json.loads((out / "scene.json").read_text())
    assert meta["seed"] == 1 and "smoke" in meta["prompt"]
    assert len(meta["sim_params"]["sources"]) == meta["sim_params"]["n_sources"]  # placed discs recorded
    first = (out / "fields.npz").read_bytes()
    assert main(["simulate", "--size=16", "--frames=6", "--seed=1", f"--out={out}", "--quiet"]) == 0
    assert (out / "fields.npz").read_bytes() == first  # deterministic, no zip timestamps


def test_build_dataset_command_and_rerun(tmp_path, capsys, run_cli):
    out = tmp_path / "data"
    assert main(["build-dataset", f"--out={out}", "--workers=2", *SMALL]) == 0
    assert "built 2 scene(s)" in capsys.readouterr().out
    assert len((out / "manifest.jsonl").read_text().splitlines()) == 2
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["height"], cfg["width"], cfg["n_scenes"], cfg["preset"]) == (16, 16, 2, "tiny")
    assert main(["build-dataset", f"--out={out}", *SMALL]) == 0
    assert "built 0 scene(s), 2 already done" in capsys.readouterr().out
    code, err = run_cli(["build-dataset", f"--out={out}", *SMALL, "--seed=5"])
    assert code == 2 and "--out" in err and "seed" in err


def test_simulate_with_a_scene_seed_replays_that_dataset_scene(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["build-dataset", f"--out={data}", *SMALL, "--n-scenes=1"]) == 0
    meta = json.loads((data / "scenes/s00000/scene.json").read_text())
    out = tmp_path / "replay"
    assert main(["simulate", "--size=16", "--frames=8", f"--seed={meta['seed']}", f"--out={out}", "--quiet"]) == 0
    stored = (
        np.load(data / "scenes/s00000/psi.npy").astype(np.float32)
        * np.load(data / "scenes/s00000/psi_scale.npy")[:, None, None]
    )
    with np.load(out / "fields.npz") as z:
        replay = z["psi"][2:8]  # the dataset stores frames [clip_start=2, clip_end=8)
        np.testing.assert_allclose(stored, replay, atol=1e-3 * np.abs(replay).max())
        assert (
            json.loads((out / "scene.json").read_text())["prompt"].split(" smoke")[0]
            == meta["prompt"].split(" smoke")[0]
        )


# (argv, the flag its one error line names); the first six also run through the console script
BAD_ARGUMENTS = [
    (["build-dataset", "--size=0"], "--size"),
    (["build-dataset", "--dt=-1"], "--dt"),
    (["build-dataset", "--preset=huge"], "--preset"),
    (["build-dataset", "--shard=3/2"], "--shard"),
    (["simulate", "--size=0"], "--size"),
    (["simulate", "--dt=-1"], "--dt"),
    (["build-dataset", "--height=0"], "--height"),
    (["build-dataset", "--dt=-0.5"], "--dt"),
    (["build-dataset", "--shard=two"], "--shard"),
    (["build-dataset", "--workers=0"], "--workers"),
    (["build-dataset", "--clip-end=999"], "--clip-end"),
    (["build-dataset", "--family=storm"], "--family"),
    (["build-dataset", "--n-scenes=many"], "--n-scenes"),
    (["simulate", "--frames=0"], "--frames"),
    (["simulate", "--family=storm"], "--family"),
    (["build-dataset", "--shard=1/0"], "--shard"),
    (["build-dataset", "--shard=-1/2"], "--shard"),
    (["build-dataset", "--workers=-1"], "--workers"),
    (["build-dataset", "--size=3.5"], "--size"),
    (["build-dataset", "--dt=inf"], "--dt"),
    (["simulate", "--size=abc"], "--size"),
    (["simulate", "--dt=inf"], "--dt"),
    (["simulate", "--guide-c=inf"], "--guide-c"),
    (["simulate", "--guide-alpha=nan"], "--guide-alpha"),
]


@pytest.mark.parametrize("argv, flag", BAD_ARGUMENTS)
def test_bad_arguments_give_one_line_naming_the_argument(argv, flag, tmp_path, capsys, run_cli):
    code, err = run_cli([*argv, f"--out={tmp_path / 'x'}"])
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and flag in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # nothing written for a bad command


@pytest.mark.parametrize("command", ["build-dataset", "simulate"])
def test_unwritable_out_is_one_line_error(command, tmp_path, capsys, run_cli):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    extra = SMALL if command == "build-dataset" else ["--size=16", "--frames=2", "--quiet"]
    code, err = run_cli([command, f"--out={blocker / 'sub'}", *extra])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--out" in err


@pytest.mark.parametrize("command", ["build-dataset", "simulate"])
def test_empty_out_and_unallocatable_size_are_one_line_errors(command, tmp_path, capsys, run_cli):
    extra = ["--n-scenes=1", "--quiet"] if command == "build-dataset" else ["--frames=2", "--quiet"]
    code, err = run_cli([command, "--out=", *extra])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--out" in err
    # 10^7 x 10^7 cells exceed any address space, so the allocation fails on every machine
    code, err = run_cli([command, f"--out={tmp_path / 'big'}", "--size=10000000", *extra])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--size" in err and "memory" in err


@pytest.mark.parametrize("argv, flag", BAD_ARGUMENTS[:6])
def test_console_script_prints_no_traceback(argv, flag, tmp_path):
    code = "import sys; from smoke_video.cli.main import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv, f"--out={tmp_path / 'x'}"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and flag in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "x").exists()


def test_simulate_guided_by_a_psi_file(tmp_path, capsys, run_cli):
    # a counter-clockwise vortex psi = -(x^2 + y^2) (y up): the guided flow must turn that way
    n = 24
    rows, cols = np.mgrid[0:n, 0:n] - (n - 1) / 2
    psi = (-(rows**2 + cols**2) * 0.01).astype(np.float32)
    np.save(tmp_path / "psi.npy", psi)
    common = ["simulate", "--size=24", "--frames=8", "--seed=2", "--quiet"]
    assert main([*common, f"--out={tmp_path / 'free'}"]) == 0
    assert main([*common, f"--out={tmp_path / 'g'}", f"--guide-psi={tmp_path / 'psi.npy'}", "--guide-c=0.5"]) == 0

    def circulation(folder):
        with np.load(tmp_path / folder / "fields.npz") as z:
            u, v = z["u"][-1], z["v"][-1]  # image layout, v upward
        x, up = cols, -rows
        return float((x * v - up * u).mean())  # > 0: counter-clockwise

    assert circulation("g") > 0 and circulation("g") > 5 * abs(circulation("free"))
    assert json.loads((tmp_path / "g" / "scene.json").read_text())["guide"]["c"] == 0.5
    code, err = run_cli([*common, f"--out={tmp_path / 'bad'}", f"--guide-psi={tmp_path / 'missing.npy'}"])
    assert code == 2 and err.count("\n") == 1 and "--guide-psi" in err
    (tmp_path / "empty.npy").write_bytes(b"")
    code, err = run_cli([*common, f"--out={tmp_path / 'bad'}", f"--guide-psi={tmp_path / 'empty.npy'}"])
    assert code == 2 and err.count("\n") == 1 and "--guide-psi" in err
