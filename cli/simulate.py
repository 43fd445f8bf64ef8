"""`smoke-video simulate`: one scene -> preview.mp4 (smoke | psi colormap | sketch) and fields.npz."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from smoke_video.cli import config_flags
from smoke_video.cli.errors import CLIError
from smoke_video.cli.output_dir import prepare_output_dir
from smoke_video.sim.dataset_config import ConfigError, SceneConfig


if TYPE_CHECKING:  # numpy is imported inside the functions: no work at CLI start-up
    import numpy as np


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `simulate`: one option per SceneConfig field (as `build-dataset`), plus the preview's own."""
    parser = subparsers.add_parser(
        "simulate",
        help="simulate one scene and write a preview video and its fields",
        description=(
            "Simulate one scene (the same seed -> scene recipe as build-dataset: `--seed` set to a scene's "
            "seed from its scene.json, with the same scene options, gives that scene's flow). Writes "
            "OUT/preview.mp4 (smoke | psi colormap | sketch side by side), OUT/fields.npz and OUT/scene.json."
        ),
    )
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
    parser.set_defaults(func=run)
    return parser


def scene_config(args: argparse.Namespace) -> SceneConfig:
    """The scene options as a validated SceneConfig; a bad value is a CLIError naming its option."""
    given = config_flags.config_overrides(args, SceneConfig)
    try:
        return SceneConfig(**config_flags.with_size(given, args.size))
    except ConfigError as err:
        raise config_flags.config_error(err, args.size, given) from None


def _check_args(args: argparse.Namespace) -> None:
    """Check the preview's own options; the first bad one is a CLIError naming its flag."""
    for flag, value in (("--frames", args.frames), ("--fps", args.fps)):
        if value < 1:
            raise CLIError(f"{flag}: expected an integer >= 1, got {value}")
    if args.seed < 0:
        raise CLIError(f"--seed: expected an integer >= 0, got {args.seed}")
    if not (math.isfinite(args.guide_c) and args.guide_c >= 0):
        raise CLIError(f"--guide-c: expected a finite number >= 0, got {args.guide_c}")
    if not math.isfinite(args.guide_alpha):
        raise CLIError(f"--guide-alpha: expected a finite number, got {args.guide_alpha}")


def _load_guide(args: argparse.Namespace, height: int, width: int):
    """The GuideField of `--guide-psi` (None without it); bad files are CLIErrors naming the flag."""
    import numpy as np

    from smoke_video.sim.guide import guide_from_psi_image

    if args.guide_psi is None:
        return None
    path = Path(args.guide_psi)
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.lib.npyio.NpzFile):
            with data:
                data = data["psi"]
        psi = np.asarray(data)
    except (OSError, KeyError, ValueError, EOFError) as err:  # EOFError: an empty file
        raise CLIError(
            f"--guide-psi: expected a .npy array or a .npz with key 'psi', got {str(path)!r} ({err})"
        ) from None
    try:
        return guide_from_psi_image(psi, height, width, c=args.guide_c, alpha=args.guide_alpha)
    except ValueError as err:
        raise CLIError(f"--guide-psi: {err}") from None


def write_preview(path: Path, rgb: np.ndarray, psi_rgb: np.ndarray, sketch: np.ndarray, fps: int) -> None:
    """Atomically write the side-by-side preview (F, H, 3W, 3): smoke | psi colormap | sketch, as H.264 mp4."""
    import numpy as np

    from smoke_video.video_file import write_mp4

    panel = np.concatenate([rgb, psi_rgb, np.repeat(sketch[..., None], 3, axis=-1)], axis=2)  # (F, H, 3W, 3)
    write_mp4(path, panel, fps)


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

    scene = scene_config(args)
    _check_args(args)
    height, width = scene.height, scene.width
    out = prepare_output_dir(args.out)
    setup = scene_setup(args.seed, height, width, scene.family, scene.dt, scene.physics)
    n = args.frames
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
    vmax = psi_scale(fields["psi"])  # one scale for the clip: a colour means one value in every frame
    write_preview(out / "preview.mp4", rgb, psi_to_rgb(fields["psi"], vmax=vmax), sketch, args.fps)
    sf.write_npz(out / "fields.npz", {**fields, "rgb": rgb, "sketch": sketch, "masked_sketch": masked})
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
    sf.write_text(out / "scene.json", sf.dumps(meta))
    print(f"{out / 'preview.mp4'}, {out / 'fields.npz'}: {n} frames at {height}x{width}; prompt: {meta['prompt']}")
    return 0
