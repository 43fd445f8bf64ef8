"""The studio's Gradio layout and event wiring; all logic lives in the plain modules beside this one.

Concurrency: the video U-Net's injection hook refuses concurrent calls on one pipeline instance, so Generate
runs through Gradio's queue one call at a time (`concurrency_limit=1`): a second tab waits its turn (the page
shows its queue position) and then gets its own results, in its own run folder and session state. On CPU the
stages would only share the same cores anyway, and one pipeline in memory is all the machine needs.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from smoke_video.studio import canvas
from smoke_video.studio.errors import StudioInputError, answer_refused_requests
from smoke_video.studio.run_files import new_run_dir, write_inputs, write_settings, write_stage
from smoke_video.studio.simulate_psi import simulate_from_psi
from smoke_video.studio.stages import NO_STYLE, STAGE_TITLES, STAGES, GenerationSettings, run_stages


# Gradio must not phone home: no analytics or version checks (it reads this when a Blocks is built).
os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
import gradio as gr  # noqa: E402


logger = logging.getLogger(__name__)

FPS = 8  # frame rate of the generated mp4 and GIF (the generate command's default)
CANVAS_LONG_SIDE = 512  # canvas pixels on its long side; the pipeline's aspect ratio
MAX_UPLOAD_SIZE = "64mb"  # Gradio's hard limit; `canvas.MAX_UPLOAD_BYTES` gives the readable message first
CSS = """
#status .error { color: var(--error-text-color); font-weight: 600; }
#psi img, #first-frame img { width: 100%; height: 100%; object-fit: contain; image-rendering: pixelated; }
#video video, #simulated video { image-rendering: pixelated; }
#pipeline-warning { border-left: 4px solid #e0a030; padding-left: 0.6em; }
"""


def _error(message: str) -> str:
    return f'<p class="error">{message}</p>'


def _message(action: str, err: Exception) -> str:
    """One line for a request the page's own controls cannot send (an API call with other values)."""
    reason = " ".join(str(err).split())[:300] or type(err).__name__
    return f"{action}: expected the values the page sends, got a request that fails ({type(err).__name__}: {reason})"


def build_app(
    pipe: Any,
    *,
    pipeline_name: str,
    trained: bool,
    out_root: str | os.PathLike,
    warning: str | None = None,
    defaults: GenerationSettings | None = None,
) -> gr.Blocks:
    """The studio page for `pipe` (a `SmokeVideoPipeline`); runs are written under `out_root`.

    `warning` is shown at the top of the page (e.g. that the weights are random); `defaults` sets the
    controls' initial values.
    """
    out_root = Path(out_root)
    defaults = defaults or GenerationSettings(prompt="thick white smoke, black background")
    max_frames = pipe.unet.config.motion_max_seq_length
    height, width = pipe.default_size
    scale = CANVAS_LONG_SIDE / max(height, width)
    canvas_h, canvas_w = round(height * scale), round(width * scale)

    def on_upload(path: str | None) -> tuple[Any, str, None]:
        """The uploaded sketch becomes the canvas's background; the upload box is emptied for the next one."""
        if path is None:
            return gr.skip(), "", None
        try:
            background = canvas.sketch_for_canvas(path, canvas_h, canvas_w)
        except StudioInputError as err:
            return gr.skip(), _error(str(err)), None
        except Exception as err:  # a request the page would never send (a path that was never uploaded, ...)
            raise gr.Error(_message("upload", err), print_exception=False) from None
        value = {"background": background, "layers": [], "composite": None}
        return value, "Sketch loaded: draw more strokes, or paint an erase mask on its layer.", None

    def generate(editor: dict | None, *controls: str | float | None, progress: gr.Progress = gr.Progress()):
        """The page's sketch editor and its controls, in `GenerationSettings.from_controls`' order."""
        outputs = {"psi": None, "first_frame": None, "video": None, "simulated": None, "files": [], "run": None}

        def emit(status: str) -> tuple:
            o = outputs
            files = [str(path) for path in o["files"]]
            return o["psi"], o["first_frame"], o["video"], o["simulated"], files, status, o["run"]

        try:
            sketch, erase_mask = canvas.sketch_from_editor(editor)
            settings = GenerationSettings.from_controls(*controls)
            settings.check(max_frames)
        except StudioInputError as err:  # the last results stay on the page
            yield (*[gr.skip()] * 5, _error(str(err)), gr.skip())
            return
        except Exception as err:  # a malformed request (not what the page sends): a message, not {"error": null}
            raise gr.Error(_message("generate", err), print_exception=False) from None
        run_dir = new_run_dir(out_root)
        outputs["files"] = [*write_inputs(run_dir, sketch, erase_mask)]
        outputs["files"].append(write_settings(run_dir, settings, pipeline_name, trained, FPS))

        def on_step(stage: str, done: int, total: int) -> None:
            index = STAGES.index(stage)
            progress((done, total), desc=f"stage {index + 1}/3: {STAGE_TITLES[stage]}")

        yield emit(f"Stage 1/3: {STAGE_TITLES['psi']} …")
        try:
            for result in run_stages(pipe, sketch, settings, erase_mask, on_step):
                outputs["files"] += write_stage(run_dir, result, FPS)
                if result.stage == "psi":
                    outputs["psi"] = str(run_dir / "psi.png")
                    outputs["run"] = str(run_dir)
                    status = f"ψ ready. Stage 2/3: {STAGE_TITLES['first_frame']} …"
                elif result.stage == "first_frame":  # the frame the video starts from
                    styled = result.styled_first_frame is not None
                    outputs["first_frame"] = str(run_dir / ("styled_first_frame.png" if styled else "first_frame.png"))
                    status = f"First frame ready. Stage 3/3: {STAGE_TITLES['video']} …"
                else:
                    outputs["video"] = str(run_dir / "video.mp4")
                    status = f"Done: {settings.num_frames} frames in `{run_dir}`."
                yield emit(status)
        except StudioInputError as err:
            yield emit(_error(str(err)))
        except Exception as err:  # the page gets one readable line; the console gets the traceback
            logger.exception("generation failed")
            yield emit(_error(f"Generation failed: {type(err).__name__}: {err}"))

    def simulate(run: str | None, files: list | None, size: float, frames: float, guide_c: float):
        try:
            files = [f if isinstance(f, str) else getattr(f, "path", str(f)) for f in (files or [])]
        except TypeError as err:
            raise gr.Error(_message("simulate", err), print_exception=False) from None
        if not run or not isinstance(run, str):
            return None, files, _error("Simulate from ψ: generate first (there is no ψ yet).")
        try:
            sim_files = simulate_from_psi(
                Path(run) / "psi.npy",
                Path(run) / "simulated",
                size=int(size),
                frames=int(frames),
                seed=0,
                guide_c=float(guide_c),
            )
        except StudioInputError as err:
            return None, files, _error(str(err))
        except Exception as err:
            logger.exception("simulation failed")
            return None, files, _error(f"Simulate from ψ failed: {type(err).__name__}: {err}")
        names = {path.name for path in sim_files}  # a second simulation replaces the first one's files
        files = [f for f in files if Path(f).name not in names] + [str(path) for path in sim_files]
        return str(sim_files[0]), files, f"Simulated {int(frames)} frames from ψ."

    with gr.Blocks(title="smoke-video studio", analytics_enabled=False) as demo:
        gr.Markdown(
            "# smoke-video studio\nDraw streamlines, type a prompt, **Generate**: ψ, then the first frame, then "
            "the video. **Simulate from ψ** lets the generated ψ drive a physical smoke simulation."
        )
        if warning:
            gr.Markdown(f"**Warning:** {warning}", elem_id="pipeline-warning")
        with gr.Row():
            with gr.Column(scale=1):
                editor = gr.ImageEditor(
                    label="Sketch",
                    elem_id="canvas",
                    type="numpy",
                    image_mode="RGBA",
                    sources=(),
                    canvas_size=(canvas_w, canvas_h),
                    fixed_canvas=True,
                    transforms=(),
                    brush=gr.Brush(colors=["#000000", "#e03030"], color_mode="fixed", default_size=5),
                    layers=gr.LayerOptions(
                        layers=[canvas.SKETCH_LAYER, canvas.MASK_LAYER], allow_additional_layers=False
                    ),
                )
                gr.Markdown(
                    f"Draw streamlines on layer **{canvas.SKETCH_LAYER}**; to hide part of them from the first frame, "
                    f"switch to layer **{canvas.MASK_LAYER}** (bottom right of the canvas) and paint over it (red "
                    "brush). Undo, redo and clear are at the top right."
                )
                upload = gr.File(label="Upload a sketch (an image, any polarity)", elem_id="upload", type="filepath")
                prompt = gr.Textbox(label="Prompt", value=defaults.prompt, elem_id="prompt")
                negative = gr.Textbox(label="Negative prompt", value=defaults.negative_prompt or "")
                with gr.Row():
                    seed = gr.Number(label="Seed", value=defaults.seed, precision=0, minimum=0, elem_id="seed")
                    num_frames = gr.Slider(
                        1, max_frames, defaults.num_frames, step=1, label="Frames", elem_id="frames"
                    )
                    steps = gr.Slider(1, 100, defaults.steps, step=1, label="Steps (sketch → ψ)", elem_id="steps")
                with gr.Row():
                    guidance_default = defaults.guidance_scale
                    if guidance_default is None:  # the model's recorded default
                        guidance_default = pipe.config.video_guidance_scale
                    guidance = gr.Slider(0.0, 15.0, guidance_default, step=0.5, label="Guidance")
                    motion = gr.Slider(0.0, 2.0, defaults.motion_scale, step=0.05, label="Motion scale")
                with gr.Row():
                    style_names = (
                        [NO_STYLE, *pipe.available_styles()] if hasattr(pipe, "available_styles") else [NO_STYLE]
                    )
                    style = gr.Dropdown(
                        style_names, value=defaults.style or NO_STYLE, label="Style (first frame)", elem_id="style"
                    )
                    style_strength = gr.Slider(
                        0.02, 1.0, defaults.style_strength, step=0.01, label="Style strength", elem_id="style-strength"
                    )
                    style_scale = gr.Slider(
                        0.0, 2.0, defaults.style_scale, step=0.1, label="Style LoRA scale", elem_id="style-scale"
                    )
                generate_button = gr.Button("Generate", variant="primary", elem_id="generate")
                status = gr.Markdown(elem_id="status")
            with gr.Column(scale=1):
                with gr.Row():
                    psi_image = gr.Image(
                        label="ψ (red +, blue −)", type="filepath", interactive=False, height=256, elem_id="psi"
                    )
                    first_frame = gr.Image(
                        label="First frame", type="filepath", interactive=False, height=256, elem_id="first-frame"
                    )
                with gr.Row():
                    video = gr.Video(label="Generated", interactive=False, autoplay=True, loop=True, elem_id="video")
                    simulated = gr.Video(
                        label="Simulated from ψ", interactive=False, autoplay=True, loop=True, elem_id="simulated"
                    )
                with gr.Row():
                    sim_size = gr.Slider(
                        16, 256, min(max(height, width), 128), step=16, label="Simulation grid", elem_id="sim-size"
                    )
                    sim_frames = gr.Slider(8, 240, 48, step=8, label="Simulated frames", elem_id="sim-frames")
                    guide_c = gr.Slider(0.0, 2.0, 1.0, step=0.1, label="Guidance strength c")
                simulate_button = gr.Button("Simulate from ψ", elem_id="simulate")
                downloads = gr.File(
                    label="Downloads", file_count="multiple", interactive=False, height=320, elem_id="downloads"
                )
        run_state = gr.State(None)  # this tab's last run folder

        upload.upload(on_upload, upload, [editor, status, upload])
        generate_button.click(
            generate,
            [editor, prompt, negative, seed, num_frames, steps, guidance, motion, style, style_strength, style_scale],
            [psi_image, first_frame, video, simulated, downloads, status, run_state],
            show_progress_on=video,  # the per-stage progress bar; ψ and the first frame stay visible as they come
            concurrency_limit=1,
            concurrency_id="pipeline",
        )
        simulate_button.click(
            simulate,
            [run_state, downloads, sim_size, sim_frames, guide_c],
            [simulated, downloads, status],
            show_progress_on=simulated,
            concurrency_limit=1,
            concurrency_id="simulation",
        )
    answer_refused_requests(demo)
    return demo


def launch(demo: gr.Blocks, host: str, port: int, out_root: str | os.PathLike) -> str:
    """Serve `demo` locally in a background thread (no share link, queue on); return its local URL."""
    _, url, _ = demo.queue().launch(
        server_name=host,
        server_port=port,
        share=False,
        inbrowser=False,
        prevent_thread_lock=True,
        quiet=True,
        ssr_mode=False,
        show_error=True,  # an error Gradio raises itself (a payload that does not preprocess) says what it is
        allowed_paths=[str(out_root)],
        max_file_size=MAX_UPLOAD_SIZE,
        css=CSS,
    )
    return url
