"""Dataset builder: simulate each scene, derive its stored fields, write it atomically (Dissertation Sec. 7.1.1-7.1.2).

Per scene: smoke frames (render), psi per frame, streamline sketch and masked sketch per
frame, prompt, parameters and seed (file layout in `smoke_video.sim.scene_files`). Scenes
are independent, so they run in `workers` processes and in shards (`index % n == i`); a
scene is done once its `scene.json` exists, which makes a rerun of the same command resume.
Derived fields are computed only for the stored clip frames; frames after the clip are
never simulated because nothing of them is stored.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import dataclasses
import json
import multiprocessing
import os
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from tqdm.auto import tqdm

from smoke_video.psi_image import psi_scale
from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_config import DatasetConfig
from smoke_video.sim.dataset_layout import CONFIG_JSON, MANIFEST, MANIFEST_KEYS
from smoke_video.sim.derive_frame import FrameDeriver
from smoke_video.sim.params import SimParams
from smoke_video.sim.prompt import DriftMeter, make_prompt
from smoke_video.sim.render import THICKNESS_OPACITY, RenderParams, background_image, fit_gain
from smoke_video.sim.scene import SceneSetup, scene_setup
from smoke_video.sim.simulate import run_frames, warm_up


class OutputError(ValueError):
    """The output directory cannot take this build (unwritable, or built with another config)."""


@dataclass(frozen=True)
class BuildResult:
    """What one `build_dataset` call did."""

    built: int  # scenes simulated and written by this call
    skipped: int  # scenes of this shard that were already complete
    complete: int  # complete scenes in the directory afterwards (all shards)
    total: int  # scenes in the config
    # Seconds per stage summed over the built scenes: wall clock, and the workers' CPU time.
    stage_seconds: dict[str, float] = dataclasses.field(default_factory=dict)
    stage_cpu_seconds: dict[str, float] = dataclasses.field(default_factory=dict)


def scene_seed(root_seed: int, index: int) -> int:
    """Seed of scene `index`: 63 bits from SeedSequence([root_seed, index]) (independent per scene)."""
    state = np.random.SeedSequence([root_seed, index]).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1]))


def scene_split(cfg: DatasetConfig, index: int) -> str:
    """'train' / 'val' / 'test' of scene `index`: a seeded permutation cut by the split fractions."""
    order = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5911])).permutation(cfg.n_scenes)
    n_test = int(round(cfg.test_fraction * cfg.n_scenes))
    n_val = int(round(cfg.val_fraction * cfg.n_scenes))
    rank = int(np.nonzero(order == index)[0][0])
    return "test" if rank < n_test else "val" if rank < n_test + n_val else "train"


class Stopwatch:
    """Wall-clock and CPU seconds per stage, accumulated by `lap(stage)` (time since the previous lap)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}  # wall clock
        self.cpu_seconds: dict[str, float] = {}  # this process's CPU time (unaffected by other load)
        self._wall, self._cpu = time.perf_counter(), time.process_time()

    def lap(self, stage: str) -> None:
        """Add the time since the previous lap to `stage`."""
        wall, cpu = time.perf_counter(), time.process_time()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + wall - self._wall
        self.cpu_seconds[stage] = self.cpu_seconds.get(stage, 0.0) + cpu - self._cpu
        self._wall, self._cpu = wall, cpu


def _jsonable(obj: Any) -> Any:
    """Plain Python types for json (numpy scalars, tuples)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


class _Clip(NamedTuple):
    """The stored products of one scene's clip, before they are written."""

    psi: np.ndarray  # (F, H, W) psi / scale, cfg.psi_dtype
    scales: np.ndarray  # (F,) float32 max |psi| per frame
    pngs: tuple[list[bytes], list[bytes], list[bytes]]  # rgb, sketch, masked sketch PNGs per frame
    drift: DriftMeter  # the clip's motion statistics (for the prompt)
    params: SimParams  # the scene's parameters with the sources resolved (explicit discs)
    render: RenderParams  # the scene's look with the gain fitted to the clip


def _derive_clip(cfg: DatasetConfig, setup: SceneSetup, watch: Stopwatch) -> _Clip:
    """Simulate up to clip_end, derive psi and sketch per stored frame, fit the render's gain, render and mask."""
    n, h, w = cfg.clip_length, cfg.height, cfg.width
    psi = np.empty((n, h, w), dtype=cfg.psi_dtype)  # (F, H, W), psi / scale
    scales = np.empty(n, dtype=np.float32)  # (F,)
    density = np.empty((n, h, w), dtype=np.float32)  # (F, H, W) image layout, rendered after the clip
    sketch = np.empty((n, h, w), dtype=np.uint8)  # (F, H, W)
    derive = FrameDeriver(
        h, w, cfg.sketch_k, cfg.sketch_step, cfg.sketch_separation, cfg.mask_threshold, cfg.mask_dilation
    )
    drift = DriftMeter()
    watch.lap("setup")
    state, params, fields = warm_up(setup.params, setup.sim_rng)
    # Frames after the clip are not simulated: nothing of them is stored.
    states = run_frames(state, params, fields, cfg.clip_end, cfg.steps_per_frame)
    stored = 0
    for frame, state in enumerate(states):
        watch.lap("simulate")
        if frame < cfg.clip_start:
            continue
        f = frame - cfg.clip_start
        frame_fields, sketch[f] = derive.flow(state, watch.lap)
        scales[f] = psi_scale(frame_fields.psi)
        psi[f] = frame_fields.psi / scales[f]
        density[f] = frame_fields.density
        drift.add(frame_fields.density, frame_fields.u, frame_fields.v)
        stored += 1
    render = setup.render
    gain = fit_gain(density[:stored], THICKNESS_OPACITY[render.thickness])
    if np.isfinite(gain):  # no smoke at all: keep the drawn gain
        render = dataclasses.replace(render, gain=round(gain, 6))
    background = background_image(render, h, w)
    pngs: tuple[list[bytes], list[bytes], list[bytes]] = ([], [], [])
    for f in range(stored):
        _, rgb, masked = derive.picture(density[f], sketch[f], render, background)
        watch.lap("render+mask")
        for out, image in zip(pngs, (rgb, sketch[f], masked)):
            out.append(sf.encode_png(image, cfg.png_level))
        watch.lap("png")
    return _Clip(psi, scales, pngs, drift, params, render)


def build_scene(cfg: DatasetConfig, root: Path, index: int) -> tuple[dict[str, Any], Stopwatch]:
    """Simulate scene `index`, write its files and (last) its scene.json; returns (metadata, time per stage)."""
    watch = Stopwatch()
    seed = scene_seed(cfg.seed, index)
    setup = scene_setup(seed, cfg.height, cfg.width, cfg.family, cfg.dt, cfg.physics)
    scene_dir = root / "scenes" / sf.scene_name(index)
    scene_dir.mkdir(parents=True, exist_ok=True)
    sf.remove_stale_temporaries(scene_dir, sf.SCENE_FILES)
    n, h, w = cfg.clip_length, cfg.height, cfg.width
    try:
        clip = _derive_clip(cfg, setup, watch)
    except (FloatingPointError, ArithmeticError, RuntimeError, ValueError) as err:
        raise RuntimeError(f"scene {index} (seed {seed}): {err}") from err
    if len(clip.pngs[0]) != n:
        raise RuntimeError(
            f"scene {index} (seed {seed}): expected {n} stored frames, the simulator gave {len(clip.pngs[0])}"
        )

    for name, pngs in zip(sf.IMAGE_ARCHIVES, clip.pngs):
        sf.write_png_zip(scene_dir / name, pngs)
    sf.write_npy(scene_dir / "psi.npy", clip.psi)
    sf.write_npy(scene_dir / "psi_scale.npy", clip.scales)

    motion = clip.drift.summary(setup.params.family)
    pairs = np.sort(setup.pair_rng.choice(n, size=cfg.pairs_per_scene, replace=False))
    meta = {
        "format_version": sf.FORMAT_VERSION,
        "scene": sf.scene_name(index),
        "index": index,
        "seed": seed,
        "split": scene_split(cfg, index),
        "prompt": make_prompt(clip.render, motion),
        "height": h,
        "width": w,
        "n_frames": n,
        "first_sim_frame": cfg.clip_start,
        "video_fps": cfg.video_fps,
        "pair_frames": pairs.tolist(),
        "psi_abs_max": float(clip.scales.max()),
        "sim_params": clip.params.to_dict(),  # sources resolved: SimParams.from_dict replays the scene
        "render_params": dataclasses.asdict(clip.render),
        "motion": dataclasses.asdict(motion),
        "files": {name: sf.file_record(scene_dir / name) for name in (*sf.IMAGE_ARCHIVES, *sf.ARRAY_FILES)},
    }
    meta = _jsonable(meta)
    sf.write_scene_json(scene_dir, meta)
    watch.lap("write")
    return meta, watch


def prepare_output(cfg: DatasetConfig, root: Path) -> None:
    """Create `root` and save config.json; a directory built with another config is refused."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=root):  # unique name: shards may probe one directory at once
            pass
    except OSError as err:
        raise OutputError(f"expected a writable directory, got {str(root)!r} ({err.strerror or err})") from None
    path = root / CONFIG_JSON
    wanted = cfg.to_dict()
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise OutputError(
                f"expected a new directory or one built with the same config, got {str(root)!r} whose config.json "
                f"is unreadable ({err}); move it away (or pick another --out) to build here"
            ) from None
        try:  # read through from_dict, so a config.json of the same config in an older spelling still matches
            old = DatasetConfig.from_dict(old).to_dict()
        except (ValueError, TypeError):  # ConfigError is a ValueError: compare the raw keys then
            pass
        if old != wanted:
            raise OutputError(
                f"expected a new directory or one built with the same config, got {str(root)!r} whose "
                f"config.json differs in {config_diff(old, wanted)}"
            )
    else:
        sf.write_text(path, sf.dumps(wanted))


def config_diff(old: Any, new: dict[str, Any], limit: int = 8) -> str:
    """The keys whose values differ, as "key: old -> new" (a missing key shows as <absent>), at most `limit`."""
    if not isinstance(old, dict):
        return f"everything: it holds a {type(old).__name__}, not a config"
    absent = "<absent>"
    keys = sorted(k for k in {*old, *new} if old.get(k, absent) != new.get(k, absent))
    parts = [f"{k}: {old.get(k, absent)!r} -> {new.get(k, absent)!r}" for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return ", ".join(parts) + more


def write_manifest(cfg: DatasetConfig, root: Path) -> int:
    """Rewrite manifest.jsonl from the complete scenes on disk (sorted by index); returns their number."""
    lines = []
    for index in range(cfg.n_scenes):
        scene_dir = root / "scenes" / sf.scene_name(index)
        meta = sf.read_scene_json(scene_dir)
        if meta is None:
            continue
        entry = {k: meta[k] for k in MANIFEST_KEYS}
        entry["files"] = {**meta["files"], sf.SCENE_JSON: sf.file_record(scene_dir / sf.SCENE_JSON)}
        lines.append(json.dumps(entry, sort_keys=True, separators=(",", ":")) + "\n")
    sf.write_text(root / MANIFEST, "".join(lines))
    return len(lines)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent(parent: int) -> None:
    """Make this process exit when `parent` does (Linux: PR_SET_PDEATHSIG; elsewhere a watchdog thread)."""
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:

        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _init_worker(parent: int) -> None:
    """Worker set-up: die with the parent process (a killed build leaves no orphans); one OpenCV thread."""

    _die_with_parent(parent)
    cv2.setNumThreads(1)


def build_dataset(
    cfg: DatasetConfig,
    root: str | Path,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
    verify: bool = False,
) -> BuildResult:
    """Build (or finish) the scenes of shard `shard` = (i, n) of `cfg` under `root`, then rewrite the manifest.

    A scene counts as done when its scene.json lists files of the right sizes; `verify` also
    checks their sha256 (reads everything) and rebuilds scenes that fail.
    """
    i, n = shard
    if not (isinstance(n, int) and n >= 1 and isinstance(i, int) and 0 <= i < n):
        raise ValueError(f"shard: expected (i, n) with 0 <= i < n, got {shard}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    root = Path(root)
    prepare_output(cfg, root)
    mine = [k for k in range(cfg.n_scenes) if k % n == i]
    todo = [k for k in mine if sf.read_scene_json(root / "scenes" / sf.scene_name(k), verify) is None]
    bar = tqdm(total=len(todo), desc=f"scenes (shard {i}/{n})", unit="scene", disable=not progress)
    stages: dict[str, float] = {}
    cpu: dict[str, float] = {}

    def done(watch: Stopwatch) -> None:
        for stage in watch.seconds:
            stages[stage] = stages.get(stage, 0.0) + watch.seconds[stage]
            cpu[stage] = cpu.get(stage, 0.0) + watch.cpu_seconds[stage]
        bar.update()

    if workers == 1 or len(todo) <= 1:
        for k in todo:
            done(build_scene(cfg, root, k)[1])
    else:
        ctx = multiprocessing.get_context("spawn")
        pool = cf.ProcessPoolExecutor(
            min(workers, len(todo)), mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),)
        )
        with pool:
            futures = [pool.submit(build_scene, cfg, root, k) for k in todo]
            try:
                for fut in cf.as_completed(futures):
                    done(fut.result()[1])
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    bar.close()
    if n == 1:
        sf.remove_stale_temporaries(root, (MANIFEST, CONFIG_JSON))
    complete = write_manifest(cfg, root)
    return BuildResult(len(todo), len(mine) - len(todo), complete, cfg.n_scenes, stages, cpu)
