"""`smoke-video simulate`: one scene -> preview.mp4 (smoke | psi colormap | sketch) and fields.npz."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from smoke_video import budget
from smoke_video.atomic import atomic_paths
from smoke_video.cli import config_flags
from smoke_video.cli.errors import CLIError
from smoke_video.cli.output_dir import prepare_output_dir
from smoke_video.sim.dataset_config import MAX_COUNT, MAX_SEED, ConfigError, SceneConfig


if TYPE_CHECKING:  # numpy is imported inside the functions: no work at CLI start-up
    import numpy as np


COMMAND = "simulate"
HELP = "simulate one scene and write a preview video and its fields"
DESCRIPTION = (
    "Simulate one scene (the same seed -> scene recipe as build-dataset: `--seed` set to a scene's "
    "seed from its scene.json, with the same scene options, gives that scene's flow). Writes "
    "OUT/preview.mp4 (smoke | psi colormap | sketch side by side), OUT/fields.npz and OUT/scene.json."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`simulate`'s options: one per SceneConfig field (as `build-dataset`), plus the preview's own."""
    config_flags.add_size_flag(parser)
    group = parser.add_argument_group("scene options (the dataset's SceneConfig fields)")
    config_flags.add_config_flags(group, SceneConfig, SceneConfig())
    parser.add_argument("--frames", type=int, default=120, help="output frames (default: 120)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    parser.add_argument("--fps", type=int, default=24, help="preview frame rate (default: 24)")
    parser.add_argument(
        "--guide-psi",
        default=None,
        help="guide the smoke with this stream function (Dissertation eq. 5.11-5.12): a .npy (H, W) or a .npz "
        "with key 'psi' (e.g. a SketchToStreamPipeline output), image layout, resized to the grid",
    )
    parser.add_argument("--guide-c", type=float, default=1.0, help="guidance strength c (default: 1.0)")
    parser.add_argument("--guide-alpha", type=float, default=0.0, help="upward force alpha per unit density (0)")
    parser.add_argument("--out", default="outputs/preview", help="output directory (default: outputs/preview)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def scene_config(args: argparse.Namespace) -> SceneConfig:
    """The scene options as a validated SceneConfig; a bad value is a CLIError naming its option."""
    given = config_flags.config_overrides(args, SceneConfig)
    try:
        return SceneConfig(**config_flags.with_size(given, args.size))
    except ConfigError as err:
        raise config_flags.config_error(err, args.size, given) from None


MAX_FRAMES = MAX_COUNT
MAX_FPS = 1000
MAX_GUIDE_ALPHA = 100.0  # upward force per unit density (cells per unit time^2)
# bytes per pixel and frame kept for the whole clip: density, u, v, psi (float32), rgb, sketch, masked sketch
BYTES_PER_PIXEL_FRAME = 4 * 4 + 3 + 1 + 1


def _check_args(args: argparse.Namespace) -> None:
    """Check the preview's own options; the first bad one is a CLIError naming its flag."""
    for flag, value, high in (("--frames", args.frames, MAX_FRAMES), ("--fps", args.fps, MAX_FPS)):
        if not 1 <= value <= high:
            raise CLIError(f"{flag}: expected an integer in [1, {high:,}], got {value:,}")
    if not 0 <= args.seed <= MAX_SEED:
        raise CLIError(f"--seed: expected an integer in [0, 2**63 - 1], got {args.seed}")
    if not (math.isfinite(args.guide_c) and 0 <= args.guide_c < 2):
        raise CLIError(
            f"--guide-c: expected a number in [0, 2) (c/dt relaxes the velocity toward the guide; c >= 2 "
            f"overshoots and diverges), got {args.guide_c}"
        )
    if not (math.isfinite(args.guide_alpha) and abs(args.guide_alpha) <= MAX_GUIDE_ALPHA):
        raise CLIError(
            f"--guide-alpha: expected a number in [-{MAX_GUIDE_ALPHA:g}, {MAX_GUIDE_ALPHA:g}], got {args.guide_alpha}"
        )


def _check_budget(scene: SceneConfig, frames: int, warmup_steps: int) -> None:
    """Refuse, with the estimate, a run that cannot fit in memory or cannot finish."""
    try:
        needed = frames * scene.height * scene.width * BYTES_PER_PIXEL_FRAME
        budget.check_memory("--size/--frames", needed, f"{frames:,} frames at {scene.height}x{scene.width}")
        steps = warmup_steps + frames * scene.steps_per_frame
        budget.check_simulation("--frames/--steps-per-frame", scene.height, scene.width, steps, "this scene")
    except budget.BudgetError as err:
        raise CLIError(str(err)) from None


def _load_guide(args: argparse.Namespace, height: int, width: int):
    """The GuideField of `--guide-psi` (None without it); bad files are CLIErrors naming the flag."""
    import numpy as np

    from smoke_video.sim.guide import guide_from_psi_image

    if args.guide_psi is None:
        return None
    path = Path(args.guide_psi)
    if path.is_dir():
        raise CLIError(f"--guide-psi: expected a .npy or .npz file, got {str(path)!r} (a directory)")
    if not path.is_file():
        raise CLIError(f"--guide-psi: expected a .npy or .npz file, got {str(path)!r} (not found)")
    with open(path, "rb") as fh:
        magic = fh.read(6)
    if magic != b"\x93NUMPY" and not magic.startswith(b"PK"):
        kind = "a PNG image" if magic.startswith(b"\x89PNG") else "an empty file" if not magic else "no NumPy header"
        raise CLIError(f"--guide-psi: expected a .npy or .npz file, got {str(path)!r} ({kind})")
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.lib.npyio.NpzFile):
            with data:
                data = data["psi"]
        psi = np.asarray(data)
    except (OSError, KeyError, ValueError, EOFError) as err:  # EOFError: an empty file
        reason = " ".join(str(err).split())
        raise CLIError(
            f"--guide-psi: expected a .npy array or a .npz with key 'psi', got {str(path)!r} ({reason})"
        ) from None
    if not np.issubdtype(psi.dtype, np.floating):
        raise CLIError(f"--guide-psi: expected a float stream function (H, W), got dtype {psi.dtype}")
    try:
        guide = guide_from_psi_image(psi, height, width, c=args.guide_c, alpha=args.guide_alpha)
    except ValueError as err:
        raise CLIError(f"--guide-psi: {err}") from None
    return guide


def _check_guide_speed(guide, params) -> None:
    """The solver moves values at most cfl x max_substeps cells per step: a faster guide cannot be followed."""
    import numpy as np

    limit = params.cfl * params.max_substeps  # cells per step
    speed = float(max(np.abs(guide.u).max(), np.abs(guide.v).max())) * params.dt
    if not speed <= limit:
        raise CLIError(
            f"--guide-psi: expected a stream function the solver can follow (at most {limit:g} cells per step: "
            f"cfl {params.cfl:g} x {params.max_substeps} substeps), got a guide speed of {speed:.3g} cells per step"
        )


def preview_panel(rgb: np.ndarray, psi_rgb: np.ndarray, sketch: np.ndarray) -> np.ndarray:
    """The side-by-side preview frames (F, H, 3W, 3): smoke | psi colormap | sketch."""
    import numpy as np

    return np.concatenate([rgb, psi_rgb, np.repeat(sketch[..., None], 3, axis=-1)], axis=2)  # (F, H, 3W, 3)


def run(args: argparse.Namespace) -> int:
    """Simulate one scene and write preview.mp4, fields.npz and scene.json; 0 on success."""
    import dataclasses

    import numpy as np
    from tqdm.auto import tqdm

    from smoke_video.psi_image import psi_scale, psi_to_rgb
    from smoke_video.sim import scene_files as sf
    from smoke_video.sim.derive_frame import FrameDeriver
    from smoke_video.sim.prompt import DriftMeter, make_prompt
    from smoke_video.sim.render import THICKNESS_OPACITY, background_image, fit_gain
    from smoke_video.sim.scene import scene_setup
    from smoke_video.sim.simulate import run_frames, warm_up
    from smoke_video.video_file import encode_mp4

    scene = scene_config(args)
    _check_args(args)
    height, width = scene.height, scene.width
    out = prepare_output_dir(args.out)
    setup = scene_setup(args.seed, height, width, scene.family, scene.dt, scene.physics)
    n = args.frames
    _check_budget(scene, n, setup.params.warmup_steps)
    keys = ("density", "u", "v", "psi")
    try:
        fields = {k: np.empty((n, height, width), np.float32) for k in keys}  # (F, H, W) each, image layout
        rgb = np.empty((n, height, width, 3), np.uint8)
        sketch = np.empty((n, height, width), np.uint8)
        masked = np.empty((n, height, width), np.uint8)
    except MemoryError:
        raise CLIError(f"--size/--frames: {n} frames at {height}x{width} do not fit in memory") from None
    derive = FrameDeriver(
        height,
        width,
        scene.sketch_k,
        scene.sketch_step,
        scene.sketch_separation,
        scene.mask_threshold,
        scene.mask_dilation,
    )
    guide = _load_guide(args, height, width)
    if guide is not None:
        _check_guide_speed(guide, setup.params)
    try:
        state, params, forcing = warm_up(setup.params, setup.sim_rng, guide=guide)  # params: sources resolved
        states = run_frames(state, params, forcing, n, scene.steps_per_frame, guide)
        for f, state in enumerate(tqdm(states, total=n, desc="frames", unit="frame", disable=args.quiet)):
            frame_fields, sketch[f] = derive.flow(state)
            for k in keys:
                fields[k][f] = getattr(frame_fields, k)
    except (RuntimeError, ArithmeticError, ValueError) as err:
        raise CLIError(f"simulation failed (seed {args.seed}): {err}") from None
    render = setup.render  # the gain fitted to the clip, as build-dataset does
    gain = fit_gain(fields["density"], THICKNESS_OPACITY[render.thickness])
    if np.isfinite(gain):
        render = dataclasses.replace(render, gain=round(gain, 6))
    background = background_image(render, height, width)
    for f in range(n):
        _, rgb[f], masked[f] = derive.picture(fields["density"][f], sketch[f], render, background)

    drift = DriftMeter()
    drift.add(fields["density"], fields["u"], fields["v"])
    motion = drift.summary(setup.params.family)
    for k in keys:  # a NaN or Inf anywhere is an error, never a file
        if not np.isfinite(fields[k]).all():
            raise CLIError(
                f"simulation failed (seed {args.seed}): expected finite {k}, got NaN or Inf; nothing written"
            )
    vmax = psi_scale(fields["psi"])  # one scale for the clip: a colour means one value in every frame
    meta = {
        "seed": args.seed,
        "prompt": make_prompt(render, motion),
        "sim_params": params.to_dict(),
        "render_params": dataclasses.asdict(render),
        "frames": n,
        "steps_per_frame": scene.steps_per_frame,
        "psi_vmax": vmax,
        "guide": None if guide is None else {"psi": str(args.guide_psi), "c": args.guide_c, "alpha": args.guide_alpha},
    }
    targets = [out / "preview.mp4", out / "fields.npz", out / "scene.json"]
    with atomic_paths(targets) as (preview_tmp, fields_tmp, meta_tmp):  # the three files together, or none
        encode_mp4(preview_tmp, preview_panel(rgb, psi_to_rgb(fields["psi"], vmax=vmax), sketch), args.fps, targets[0])
        sf.write_npz_to(fields_tmp, {**fields, "rgb": rgb, "sketch": sketch, "masked_sketch": masked})
        meta_tmp.write_text(sf.dumps(meta), encoding="utf-8")
    print(f"{out / 'preview.mp4'}, {out / 'fields.npz'}: {n} frames at {height}x{width}; prompt: {meta['prompt']}")
    return 0
