"""`smoke-video studio`: the local web app (Gradio) to draw a sketch, generate a smoke video and simulate from ψ.

The page is `smoke_video.studio.app`; this module loads the pipeline, serves the page and prints its URL.
"""

from __future__ import annotations

import argparse
import signal
import tempfile

from smoke_video.cli.errors import CLIError
from smoke_video.cli.generate import PRESETS, load_pipeline
from smoke_video.cli.output_dir import prepare_output_dir


RANDOM_FALLBACK = "tiny"


def default_pipeline() -> tuple[str, str | None]:
    """(pipeline folder or preset, warning or None): the bundled trained pipeline if one is installed.

    The one place that knows where the shipped model lives: `smoke_video.pretrained.default_pipeline_path()`
    when that exists and returns a folder; else the random-weight `tiny` preset, with a warning for the page.
    """
    try:
        from smoke_video.pretrained import default_pipeline_path

        path = default_pipeline_path()
    except (ImportError, OSError, ValueError) as err:
        reason = f"({type(err).__name__}: {err})"
    else:
        if path is not None:
            return str(path), None
        reason = "(none is bundled)"
    return RANDOM_FALLBACK, (
        f"no trained pipeline is installed {reason}, so the studio runs the `{RANDOM_FALLBACK}` preset with "
        "random weights: the video shows the mechanics, not smoke. Start it with `--pipeline FOLDER` "
        "(a folder written by SmokeVideoPipeline.save_pretrained)."
    )


COMMAND = "studio"
HELP = "open the web app: draw a sketch, generate a smoke video, simulate from its psi"
DESCRIPTION = (
    "Serve the smoke-video studio locally (Gradio; no share link, no analytics) and print its URL. "
    "Each run's files (sketch, psi.npy, psi.png, first_frame.png, video.mp4, video.gif, ...) go to "
    "OUT/<time>-<id>/."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--pipeline",
        default=None,
        help="a folder written by SmokeVideoPipeline.save_pretrained, or a preset name "
        f"{sorted(PRESETS)} / a JSON or YAML config (random weights; the page says so). Default: the bundled trained "
        f"pipeline, or `{RANDOM_FALLBACK}` (random) where none is installed",
    )
    parser.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)"
    )
    parser.add_argument("--port", type=int, default=7860, help="port (default: 7860)")
    parser.add_argument("--out", default=None, help="folder for the runs' files (default: a new temporary folder)")


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise CLIError(f"--port: expected an integer in [1, 65535], got {args.port}")
    if not args.host.strip():
        raise CLIError("--host: expected an address, got an empty string")
    out = prepare_output_dir(args.out) if args.out else tempfile.mkdtemp(prefix="smoke-video-studio-")

    from diffusers.utils import logging as diffusers_logging

    diffusers_logging.set_verbosity_error()  # as `generate`: our messages, not library chatter
    spec, warning = (args.pipeline, None) if args.pipeline else default_pipeline()
    pipe = load_pipeline(spec)
    record = pipe.provenance
    trained = record is not None and not record.is_random  # as `generate` records it
    if not trained and warning is None:
        warning = f"`--pipeline {spec}` has random weights: the video shows the mechanics, not smoke."
    pipe.set_progress_bar_config(disable=True)

    from smoke_video.studio.app import build_app, launch

    demo = build_app(pipe, pipeline_name=spec, trained=trained, out_root=out, warning=warning)
    try:
        url = launch(demo, args.host, args.port, out)
    except OSError as err:
        raise CLIError(f"--port: could not listen on {args.host}:{args.port} ({err})") from None
    if warning:
        print(f"warning: {warning}")
    print(f"smoke-video studio: {url}  (runs in {out}; Ctrl+C stops)", flush=True)
    # Ctrl+C stops the studio even when it was started with SIGINT ignored (a disposition children inherit, e.g.
    # from a parent that ignores it while it runs workers): restore Python's KeyboardInterrupt handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        demo.block_thread()
    finally:
        demo.close()
    return 0
