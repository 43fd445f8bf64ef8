"""Dataset builder: determinism, resume after a kill, shards, splits, stored content."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from smoke_video.checksum import sha256_file
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_build import OutputError, build_dataset, scene_seed, scene_split
from smoke_video.sim.dataset_config import ConfigError, DatasetConfig, preset_config
from smoke_video.sim.scene import scene_setup


# 32^2, 6 scenes of 12 stored frames: a build takes about a second.
CFG = preset_config(
    "tiny",
    height=32,
    width=32,
    n_scenes=6,
    n_frames=24,
    clip_start=8,
    clip_end=20,
    sample_frames=4,
    pairs_per_scene=3,
    val_fraction=0.2,
    test_fraction=0.2,
    seed=7,
)
CLI_OVERRIDES = [
    "--size=32",
    "--n-scenes=6",
    "--n-frames=24",
    "--clip-start=8",
    "--clip-end=20",
    "--sample-frames=4",
    "--pairs-per-scene=3",
    "--val-fraction=0.2",
    "--test-fraction=0.2",
    "--seed=7",
]


def tree_bytes(root: Path) -> dict[str, bytes]:
    """Every file under root (relative path -> bytes)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("reference")
    result = build_dataset(CFG, root, workers=1, progress=False)
    assert (result.built, result.skipped, result.complete, result.total) == (6, 0, 6, 6)
    return root


def test_layout_and_manifest_checksums(reference):
    lines = [json.loads(line) for line in (reference / "manifest.jsonl").read_text().splitlines()]
    assert [e["index"] for e in lines] == list(range(6))
    for entry in lines:
        scene_dir = reference / "scenes" / entry["scene"]
        assert sorted(entry["files"]) == sorted(sf.SCENE_FILES)
        for name, record in entry["files"].items():
            assert sha256_file(scene_dir / name) == record["sha256"]
        meta = json.loads((scene_dir / "scene.json").read_text())
        assert meta["seed"] == scene_seed(CFG.seed, entry["index"])
        assert meta["n_frames"] == CFG.clip_length and len(meta["pair_frames"]) == CFG.pairs_per_scene
        psi = np.load(scene_dir / "psi.npy")
        assert psi.shape == (CFG.clip_length, 32, 32) and psi.dtype == np.float32
        assert np.abs(psi).max() <= 1.0
    assert DatasetConfig.from_dict(json.loads((reference / "config.json").read_text())) == CFG


def test_same_seed_gives_byte_identical_files_with_two_workers(reference, tmp_path):
    build_dataset(CFG, tmp_path, workers=2, progress=False)
    assert tree_bytes(tmp_path) == tree_bytes(reference)


def test_another_seed_gives_other_scenes(reference, tmp_path):
    build_dataset(CFG.replace(seed=8, n_scenes=1), tmp_path, progress=False)
    assert (tmp_path / "scenes/s00000/psi.npy").read_bytes() != (reference / "scenes/s00000/psi.npy").read_bytes()


def test_stored_fields_match_a_rerun_of_the_scene(reference):
    from smoke_video.sim.frame import frame_fields
    from smoke_video.sim.render import RenderParams, render_smoke
    from smoke_video.sim.simulate import simulate
    from smoke_video.sim.streamlines import streamline_sketch

    meta = json.loads((reference / "scenes/s00002/scene.json").read_text())
    setup = scene_setup(meta["seed"], 32, 32)
    states = list(simulate(setup.params, setup.sim_rng, CFG.clip_end))
    fields = frame_fields(states[CFG.clip_start + 5])
    d = reference / "scenes/s00002"
    psi = np.load(d / "psi.npy")[5].astype(np.float32) * np.load(d / "psi_scale.npy")[5]
    np.testing.assert_allclose(psi, fields.psi, atol=1e-6 * np.abs(fields.psi).max())
    # one operator turns the stored psi into the simulator's velocity (float32 storage: to round-off)
    from smoke_video.psi_image import image_velocity_from_psi

    u, v = image_velocity_from_psi(psi)
    speed = max(np.abs(fields.u).max(), np.abs(fields.v).max())
    assert max(np.abs(u - fields.u).max(), np.abs(v - fields.v).max()) <= 1e-5 * speed
    rgb = sf.PngArchive(d / "rgb.zip", rgb=True).frame(5)
    look = RenderParams(**meta["render_params"])  # the drawn look with the gain fitted to the clip
    assert (look.smoke_colour, look.background, look.thickness) == (
        setup.render.smoke_colour,
        setup.render.background,
        setup.render.thickness,
    )
    np.testing.assert_array_equal(rgb, render_smoke(fields.density, look))
    sketch = sf.PngArchive(d / "sketch.zip", rgb=False).frame(5)
    step = CFG.sketch_step * 32
    np.testing.assert_array_equal(sketch, streamline_sketch(fields.u, fields.v, out_size=(32, 32), step=step))
    masked = sf.PngArchive(d / "masked_sketch.zip", rgb=False).frame(5)
    assert np.all(masked <= sketch) and masked.sum() < sketch.sum()


def test_sketch_separation_is_a_config_field(reference, tmp_path):
    cfg = CFG.replace(n_scenes=1, sketch_separation=0.0)  # Alg. 4.2 as written: every seed traced to the end
    build_dataset(cfg, tmp_path, progress=False)
    assert json.loads((tmp_path / "config.json").read_text())["sketch_separation"] == 0.0

    def ink(root):
        archive = sf.PngArchive(root / "scenes/s00000/sketch.zip", rgb=False)
        return np.mean([(archive.frame(f) > 127).mean() for f in range(CFG.clip_length)])

    assert ink(tmp_path) > 1.3 * ink(reference)
    with pytest.raises(ConfigError, match="sketch_separation"):
        CFG.replace(sketch_separation=-0.1)


def test_stored_parameters_replay_the_scene_without_its_seed(reference):
    from smoke_video.sim.frame import frame_fields
    from smoke_video.sim.params import SimParams
    from smoke_video.sim.simulate import simulate

    meta = json.loads((reference / "scenes/s00003/scene.json").read_text())
    params = SimParams.from_dict(meta["sim_params"])
    assert params.sources is not None and len(params.sources) == params.n_sources  # where the discs went
    states = list(simulate(params, np.random.default_rng(12345), CFG.clip_end))  # rng unused: sources given
    d = reference / "scenes/s00003"
    psi = np.load(d / "psi.npy")[-1].astype(np.float32) * np.load(d / "psi_scale.npy")[-1]
    expected = frame_fields(states[-1]).psi
    np.testing.assert_allclose(psi, expected, atol=1e-3 * np.abs(expected).max())


def test_resume_after_partial_state_rebuilds_exactly(reference, tmp_path):
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)
    (tmp_path / "scenes/s00001/scene.json").unlink()  # killed before its last write
    (tmp_path / "scenes/s00004/scene.json").unlink()
    shutil.rmtree(tmp_path / "scenes/s00005")  # killed before it started
    truncated = tmp_path / "scenes/s00003/rgb.zip"  # scene.json lists a size the file no longer has
    truncated.write_bytes(truncated.read_bytes()[:100])
    stale = tmp_path / "scenes/s00001/.rgb.zip.k1ll3d.zip"  # a temporary of atomic_path, left by SIGKILL
    stale.write_bytes(b"half")
    (tmp_path / "manifest.jsonl").unlink()
    result = build_dataset(CFG, tmp_path, progress=False)
    assert (result.built, result.skipped) == (4, 2)
    assert not stale.exists()
    assert tree_bytes(tmp_path) == tree_bytes(reference)


def test_verify_rebuilds_a_scene_whose_bytes_changed(reference, tmp_path):
    shutil.copytree(reference, tmp_path, dirs_exist_ok=True)
    path = tmp_path / "scenes/s00002/psi.npy"
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01  # same size: only a checksum notices
    path.write_bytes(bytes(data))
    assert build_dataset(CFG, tmp_path, progress=False).built == 0
    assert build_dataset(CFG, tmp_path, progress=False, verify=True).built == 1
    assert tree_bytes(tmp_path) == tree_bytes(reference)


def _kill_build_after_its_first_scene(out: Path, workers: int, timeout: float, before_kill=lambda pid: None):
    """Start `smoke-video build-dataset` into `out` in a child process and SIGKILL it once a scene is complete;
    `before_kill(pid)` runs just before the kill (e.g. to list its workers)."""
    argv = ["build-dataset", f"--out={out}", f"--workers={workers}", "--quiet", *CLI_OVERRIDES]
    code = f"import sys; from smoke_video.cli.main import main; sys.exit(main({argv!r}))"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    try:
        while not list(out.glob("scenes/*/scene.json")):
            assert proc.poll() is None, "the build ended before it could be killed"
            assert time.monotonic() < deadline, f"no scene was written within {timeout:g} s"
            time.sleep(0.01)
        before_kill(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()


def test_resume_after_sigkill_matches_uninterrupted_build(reference, tmp_path):
    _kill_build_after_its_first_scene(tmp_path, workers=1, timeout=120)
    done = len(list(tmp_path.glob("scenes/*/scene.json")))
    assert 1 <= done < CFG.n_scenes, f"expected the kill mid-way, {done} of {CFG.n_scenes} scenes were complete"
    result = build_dataset(CFG, tmp_path, progress=False)
    assert result.built == CFG.n_scenes - done
    assert tree_bytes(tmp_path) == tree_bytes(reference)


def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is `pid`, from /proc."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                state, ppid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:2]
            except (OSError, ValueError):
                continue
            if int(ppid) == pid and state != "Z":
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_a_killed_parent_and_the_build_resumes_byte_identical(reference, tmp_path):
    """SIGKILL of the main build-dataset process takes its workers (and the resource tracker) with it."""
    children: list[int] = []
    _kill_build_after_its_first_scene(
        tmp_path, workers=2, timeout=180, before_kill=lambda pid: children.extend(_children(pid))
    )
    assert len(children) >= 2, f"expected the workers (and the resource tracker) as children, got {children}"
    deadline = time.monotonic() + 30
    while any(map(_alive, children)) and time.monotonic() < deadline:
        time.sleep(0.05)
    survivors = [pid for pid in children if _alive(pid)]
    for pid in survivors:  # do not leak them into the rest of the test run
        os.kill(pid, signal.SIGKILL)
    assert not survivors, f"processes outlived their killed parent: {survivors}"
    done = len(list(tmp_path.glob("scenes/*/scene.json")))
    assert done < CFG.n_scenes, f"expected the kill mid-way, all {done} scenes were complete"
    result = build_dataset(CFG, tmp_path, workers=2, progress=False)
    assert result.built == CFG.n_scenes - done
    assert tree_bytes(tmp_path) == tree_bytes(reference)


def test_union_of_shards_is_the_full_build(reference, tmp_path):
    first = build_dataset(CFG, tmp_path / "a", shard=(0, 2), progress=False)
    assert (first.built, first.complete) == (3, 3)
    assert sorted(p.name for p in (tmp_path / "a/scenes").iterdir()) == ["s00000", "s00002", "s00004"]
    build_dataset(CFG, tmp_path / "a", shard=(1, 2), progress=False)
    assert tree_bytes(tmp_path / "a") == tree_bytes(reference)
    build_dataset(CFG, tmp_path / "b", shard=(2, 3), progress=False)  # on another machine
    for name in ("s00002", "s00005"):
        assert tree_bytes(tmp_path / "b/scenes" / name) == tree_bytes(reference / "scenes" / name)


def test_no_scene_in_two_splits_and_every_split_used(reference):
    lines = [json.loads(line) for line in (reference / "manifest.jsonl").read_text().splitlines()]
    by_split = {s: {e["scene"] for e in lines if e["split"] == s} for s in ("train", "val", "test")}
    assert by_split["train"].isdisjoint(by_split["val"]) and by_split["train"].isdisjoint(by_split["test"])
    assert by_split["val"].isdisjoint(by_split["test"])
    assert sum(map(len, by_split.values())) == CFG.n_scenes
    assert (len(by_split["val"]), len(by_split["test"])) == (1, 1)
    big = CFG.replace(n_scenes=580)
    counts = {s: sum(scene_split(big, i) == s for i in range(580)) for s in ("train", "val", "test")}
    assert counts == {"train": 348, "val": 116, "test": 116}


def test_other_config_in_the_same_directory_is_refused(reference, tmp_path):
    shutil.copy(reference / "config.json", tmp_path / "config.json")
    with pytest.raises(OutputError) as info:
        build_dataset(CFG.replace(n_scenes=7, seed=8), tmp_path, progress=False)
    message = str(info.value)  # only the keys that differ, with both values
    assert "n_scenes: 6 -> 7" in message and "seed: 7 -> 8" in message and "height" not in message
    (tmp_path / "config.json").write_text('{"height": 3')  # a truncated config is named as such, not "every key"
    with pytest.raises(OutputError, match="config.json is unreadable"):
        build_dataset(CFG, tmp_path, progress=False)


@pytest.mark.parametrize(
    "field, value",
    [("height", 0), ("n_scenes", 0), ("clip_end", 99), ("family", "storm"), ("sample_fps", 3), ("sketch_step", 0.0)],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ConfigError) as info:
        CFG.replace(**{field: value})
    assert info.value.field == field


def test_paper_preset_is_the_dissertation_scale():
    paper = preset_config("paper")
    assert (paper.height, paper.width, paper.n_scenes, paper.n_frames) == (384, 384, 580, 320)
    assert (paper.clip_start, paper.clip_end, paper.sample_frames, paper.sample_fps) == (80, 240, 17, 8)
    assert paper.pairs_per_scene == 20 and paper.sketch_k == 200
    with pytest.raises(ConfigError, match="preset"):
        preset_config("huge")
