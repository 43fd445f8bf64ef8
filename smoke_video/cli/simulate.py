"""`smoke-video simulate`: one scene -> preview.mp4 (smoke | psi colormap | sketch) and fields.npz."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from smoke_video.cli.errors import CLIError
from smoke_video.cli.output_dir import prepare_output_dir


if TYPE_CHECKING:  # numpy is imported inside the functions: no work at CLI start-up
    import numpy as np


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `simulate` and its options."""
    parser = subparsers.add_parser(
        "simulate",
        help="simulate one scene and write a preview video and its fields",
        description=(
            "Simulate one scene (the same seed -> scene recipe as build-dataset: `--seed` set to a scene's "
            "seed from its scene.json, with the same size and family, gives that scene's flow). Writes "
            "OUT/preview.mp4 (smoke | psi colormap | sketch side by side), OUT/fields.npz and OUT/scene.json."
        ),
    )
    parser.add_argument("--size", type=int, default=64, help="grid size in cells, square (default: 64)")
    parser.add_argument("--height", type=int, default=None, help="grid height (overrides --size)")
    parser.add_argument("--width", type=int, default=None, help="grid width (overrides --size)")
    parser.add_argument("--frames", type=int, default=120, help="output frames (default: 120)")
    parser.add_argument("--steps-per-frame", type=int, default=1, help="solver steps per frame (default: 1)")
    parser.add_argument("--dt", type=float, default=None, help="time step (default: the scene generator's)")
    parser.add_argument("--family", default="random", help="forcing family: random, wind or noise (default: random)")
    parser.add_argument(
        "--physics",
        default="learnable",
        choices=("learnable", "paper-literal"),
        help="scene style, as build-dataset's --physics (default: learnable)",
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default: 0)")
    parser.add_argument("--fps", type=int, default=24, help="preview frame rate (default: 24)")
    parser.add_argument("--sketch-k", type=int, default=200, help="streamline seeds (default: 200)")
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


def _check_args(args: argparse.Namespace) -> tuple[int, int]:
    """(height, width) after checking every argument; the first bad one is a CLIError naming its flag."""
    import math

    from smoke_video.sim.params import FAMILIES

    height = args.height if args.height is not None else args.size
    width = args.width if args.width is not None else args.size
    for flag, value in (
        ("--height" if args.height is not None else "--size", height),
        ("--width" if args.width is not None else "--size", width),
    ):
        if value < 8:
            raise CLIError(f"{flag}: expected a grid size >= 8, got {value}")
    for flag, value in (("--frames", args.frames), ("--steps-per-frame", args.steps_per_frame), ("--fps", args.fps)):
        if value < 1:
            raise CLIError(f"{flag}: expected an integer >= 1, got {value}")
    if args.sketch_k < 1:
        raise CLIError(f"--sketch-k: expected an integer >= 1, got {args.sketch_k}")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise CLIError(f"--dt: expected a finite time step > 0, got {args.dt}")
    if args.family != "random" and args.family not in FAMILIES:
        raise CLIError(f"--family: expected 'random' or one of {FAMILIES}, got {args.family!r}")
    if args.seed < 0:
        raise CLIError(f"--seed: expected an integer >= 0, got {args.seed}")
    if not (math.isfinite(args.guide_c) and args.guide_c >= 0):
        raise CLIError(f"--guide-c: expected a finite number >= 0, got {args.guide_c}")
    if not math.isfinite(args.guide_alpha):
        raise CLIError(f"--guide-alpha: expected a finite number, got {args.guide_alpha}")
    return height, width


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
    from smoke_video.sim.dataset_config import DatasetConfig
    from smoke_video.sim.derive_frame import FrameDeriver
    from smoke_video.sim.prompt import DriftMeter, make_prompt
    from smoke_video.sim.render import THICKNESS_OPACITY, background_image, fit_gain
    from smoke_video.sim.scene import scene_setup
    from smoke_video.sim.simulate import run_frames, warm_up

    height, width = _check_args(args)
    out = prepare_output_dir(args.out)
    family = None if args.family == "random" else args.family
    setup = scene_setup(args.seed, height, width, family, args.dt, args.physics)
    n = args.frames
    keys = ("density", "u", "v", "psi")
    try:
        fields = {k: np.empty((n, height, width), np.float32) for k in keys}  # (F, H, W) each, image layout
        rgb = np.empty((n, height, width, 3), np.uint8)
        sketch = np.empty((n, height, width), np.uint8)
        masked = np.empty((n, height, width), np.uint8)
    except MemoryError:
        raise CLIError(f"--size/--frames: {n} frames at {height}x{width} do not fit in memory") from None
    look = DatasetConfig()  # the dataset's sketch and mask settings, so the preview matches the data
    derive = FrameDeriver(
        height, width, args.sketch_k, look.sketch_step, look.sketch_separation, look.mask_threshold, look.mask_dilation
    )
    guide = _load_guide(args, height, width)
    try:
        state, params, scene = warm_up(setup.params, setup.sim_rng, guide=guide)  # params: sources resolved
        states = run_frames(state, params, scene, n, args.steps_per_frame, guide)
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
        "steps_per_frame": args.steps_per_frame,
        "psi_vmax": vmax,
        "guide": None if guide is None else {"psi": str(args.guide_psi), "c": args.guide_c, "alpha": args.guide_alpha},
    }
    sf.write_text(out / "scene.json", sf.dumps(meta))
    print(f"{out / 'preview.mp4'}, {out / 'fields.npz'}: {n} frames at {height}x{width}; prompt: {meta['prompt']}")
    return 0
