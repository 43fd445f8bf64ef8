"""The style step measured against the exact styled frame: each shipped style LoRA on test first frames.

Run: python benchmarks/bench_style.py [--pipeline FOLDER] --data DATASET_DIR [--split test] [--n-scenes 20]
         [--styles inkwash pencil] [--seed 0] [--threads 1] [--out FILE.json] [--contact-sheet FILE.png]

A procedural style (sim/procedural_style.py) has an exact answer for any frame, `style(frame)`. On the first frame
of each of the split's first `--n-scenes` scenes (the dataset's true render, the frame the first-frame stage learns
to make), per style: PSNR / SSIM vs `style(frame)` of the LoRA step (the style's recorded img2img settings, its
smoke matte included), of the same step without the smoke matte (pipelines/style_matte.py; where the style has
one), of the same img2img without the LoRA (`lora_scale` 0: same prompt, strength, steps, matte and seed), and of
the unstyled frame;
the smoke's shape kept (IoU of the smoke masks of the styled and the unstyled frame, eval/style_fidelity.py; the
exact styled frame's own IoU beside it, what the style itself allows; and the IoU with the exact styled frame's
mask, which a style's own outlines or washes do not lower); the ceiling: `style(frame)` through the base's
autoencoder; how much style survives in the video: the video
stage fed the window's true ψ and the styled (or the unstyled) first frame, frame 15 of each vs
`style(frame 15 of the unstyled video)`, the gain in dB beside the same gain at frame 0; and the wall of the style
step (the LoRA's first load, and one call on one frame). Prints markdown for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import numpy as np
import torch

from smoke_video.atomic import atomic_write_text
from smoke_video.contact_sheet import contact_sheet, write_png
from smoke_video.eval.motion_control_quality import psi_image_tensor
from smoke_video.eval.pipeline_quality import reconstruct
from smoke_video.eval.style_fidelity import shape_kept, style_scores
from smoke_video.eval.video_truth_quality import VideoTruthConfig, first_windows
from smoke_video.image_range import to_signed, unit_rgb
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.style_decoding import decoding_with_style
from smoke_video.pipelines.style_library import LORA_FILE, read_style_record, resolve_style
from smoke_video.pretrained import default_pipeline_path
from smoke_video.sim.procedural_style import get_style
from smoke_video.threads import set_torch_threads


LATE_FRAME = 15
ROUND_TRIP = "style(frame) through the autoencoder"
NO_MATTE = "LoRA step without the smoke matte"


def hwc(x: torch.Tensor) -> np.ndarray:
    """(B, 3, H, W) tensor -> (B, H, W, 3) float32 array."""
    return x.permute(0, 2, 3, 1).float().cpu().numpy()


def video(
    pipe: SmokeVideoPipeline, window: dict, first: np.ndarray, frames: int, seed: int, style: object = None
) -> np.ndarray:
    """The video stage at its recorded defaults from `first` (H, W, 3) and the window's true ψ: (F, H, W, 3);
    decoded as `SmokeVideoPipeline` decodes a video styled by `style` (a `LoRAStyleStep`, or None: unstyled)."""
    psi = window["psi"][0, 0]
    first_t = torch.from_numpy(first).permute(2, 0, 1)[None]
    with decoding_with_style(pipe.video_pipeline, style):
        return pipe.video_pipeline(
            window["prompt"],
            first_frame=first_t,
            psi_images=psi_image_tensor(psi.numpy())[None],
            psi=psi[None],
            num_frames=frames,
            height=first.shape[0],
            width=first.shape[1],
            guidance_scale=1.0,
            generator=torch.Generator().manual_seed(seed),
            output_type="np",
        ).frames[0]


def measure_style(pipe: SmokeVideoPipeline, name: str, windows: list[dict], seed: int) -> dict:
    """Every figure of one style (see the module docstring), per frame and as means."""
    folder = resolve_style(pipe._style_folder(), name)
    record = read_style_record(folder)
    style = get_style(record.get("procedural_style") or name)
    start = time.perf_counter()
    on_step = pipe.load_style(name)
    load_seconds = time.perf_counter() - start
    off_step = pipe.load_style(name, lora_scale=0.0)
    free_step = None if on_step.smoke_matte is None else pipe.load_style(name, smoke_matte=None)
    frames = np.stack([unit_rgb(w["first_frame"]).permute(1, 2, 0).numpy() for w in windows])  # (N, H, W, 3)
    targets = np.stack([style(f) for f in frames])
    batch = torch.from_numpy(frames).permute(0, 3, 1, 2)
    prompts = [w["prompt"] for w in windows]  # the step's own prompt (its style.json) overrides them
    start = time.perf_counter()
    on_step(batch[:1], prompts[0], generator=torch.Generator().manual_seed(seed))
    call_seconds = time.perf_counter() - start
    on = hwc(on_step(batch, prompts, generator=torch.Generator().manual_seed(seed)))
    off = hwc(off_step(batch, prompts, generator=torch.Generator().manual_seed(seed)))
    with torch.no_grad():  # the ceiling: the exact answer itself through the base's autoencoder
        ceiling = hwc(
            unit_rgb(reconstruct(on_step.pipeline.vae, to_signed(torch.from_numpy(targets).permute(0, 3, 1, 2))))
        )
    rows = {"LoRA step": on, "img2img without LoRA": off, "unstyled frame": frames, ROUND_TRIP: ceiling}
    if free_step is not None:
        rows[NO_MATTE] = hwc(free_step(batch, prompts, generator=torch.Generator().manual_seed(seed)))
    scores = {row: style_scores(images, targets) for row, images in rows.items()}
    iou = {row: shape_kept(images, frames) for row, images in rows.items()}
    iou["exact style(frame)"] = shape_kept(targets, frames)
    iou_style = {row: shape_kept(images, targets) for row, images in rows.items()}
    # the style in the video: frame 15 (and 0) of the styled and the unstyled video vs style(the unstyled video's)
    late = {"styled": [], "unstyled": [], "styled_0": [], "unstyled_0": []}
    videos = []
    for window, styled_first, first in zip(windows, on, frames):
        plain = video(pipe, window, first, LATE_FRAME + 1, seed)
        styled = video(pipe, window, styled_first, LATE_FRAME + 1, seed, on_step)
        videos.append(styled)
        for f, suffix in ((LATE_FRAME, ""), (0, "_0")):
            target = style(plain[f])[None]
            late["styled" + suffix].append(style_scores(styled[f][None], target)["psnr"][0])
            late["unstyled" + suffix].append(style_scores(plain[f][None], target)["psnr"][0])
    mean = {row: {k: float(np.mean(v)) for k, v in s.items()} for row, s in scores.items()}
    return {
        "style": name,
        "trigger": record.get("trigger"),
        "settings": {
            **{k: record.get(k) for k in ("prompt", "strength", "lora_scale", "num_inference_steps")},
            "smoke_matte": on_step.smoke_matte,
        },
        "lora_bytes": os.path.getsize(folder / LORA_FILE),
        "mean": mean,
        "iou": {row: float(np.mean(v)) for row, v in iou.items()},
        "iou_with_style": {row: float(np.mean(v)) for row, v in iou_style.items()},
        "video": {k: float(np.mean(v)) for k, v in late.items()},
        "load_seconds": load_seconds,
        "call_seconds": call_seconds,
        "per_frame": {"scores": scores, "iou": iou, "iou_with_style": iou_style, "video_psnr": late},
        "_images": {"frames": frames, "targets": targets, "off": off, "on": on, "videos": videos},
    }


def sweep(pipe: SmokeVideoPipeline, name: str, windows: list[dict], strengths: list[float], seed: int) -> str:
    """A markdown table of the LoRA step at other img2img strengths (choose the recorded one on the val split)."""
    style = get_style(read_style_record(resolve_style(pipe._style_folder(), name)).get("procedural_style") or name)
    frames = np.stack([unit_rgb(w["first_frame"]).permute(1, 2, 0).numpy() for w in windows])
    targets = np.stack([style(f) for f in frames])
    batch = torch.from_numpy(frames).permute(0, 3, 1, 2)
    lines = [f"`{name}` by strength | PSNR LoRA on | off | SSIM on | IoU on", "|---|---|---|---|---|"]
    for strength in strengths:
        out = {}
        for scale in (1.0, 0.0):
            step = pipe.load_style(name, strength=strength, lora_scale=scale)
            out[scale] = hwc(step(batch, "", generator=torch.Generator().manual_seed(seed)))
        on, off = style_scores(out[1.0], targets), style_scores(out[0.0], targets)
        lines.append(
            f"| {strength} | {np.mean(on['psnr']):.2f} | {np.mean(off['psnr']):.2f} | {np.mean(on['ssim']):.3f} | "
            f"{np.mean(shape_kept(out[1.0], frames)):.3f} |"
        )
    return "\n".join(lines) + "\n"


def markdown(result: dict) -> str:
    m, iou, iou_style, v = result["mean"], result["iou"], result["iou_with_style"], result["video"]
    s = result["settings"]
    lines = [
        f"### `{result['style']}` (trigger `{result['trigger']}`; strength {s['strength']}, LoRA scale "
        f"{s['lora_scale']}, {s['num_inference_steps']} steps; smoke matte {s['smoke_matte']}; LoRA "
        f"{result['lora_bytes'] / 1024:.0f} KiB)",
        "",
        "| vs style(first frame) | PSNR (dB) | SSIM | smoke-mask IoU with the unstyled frame | smoke-mask IoU with "
        "style(frame) |",
        "|---|---|---|---|---|",
    ]
    for row in ("LoRA step", NO_MATTE, "img2img without LoRA", "unstyled frame", ROUND_TRIP):
        if row not in m:
            continue
        lines.append(
            f"| {row} | {m[row]['psnr']:.2f} | {m[row]['ssim']:.3f} | {iou[row]:.3f} | {iou_style[row]:.3f} |"
        )
    lines.append(f"| exact style(frame) | - | - | {iou['exact style(frame)']:.3f} | 1.000 |")
    gain = m["LoRA step"]["psnr"] - max(m["img2img without LoRA"]["psnr"], m["unstyled frame"]["psnr"])
    late_gain, first_gain = v["styled"] - v["unstyled"], v["styled_0"] - v["unstyled_0"]
    lines += [
        "",
        f"- LoRA gain over the better floor: {gain:+.2f} dB (target >= +3 dB: {'met' if gain >= 3 else 'MISSED'}); "
        f"mask IoU {iou['LoRA step']:.3f} (target >= 0.8: {'met' if iou['LoRA step'] >= 0.8 else 'MISSED'})",
        f"- In the video, vs style(the unstyled video's frame): frame 0 styled {v['styled_0']:.2f} / unstyled "
        f"{v['unstyled_0']:.2f} dB ({first_gain:+.2f}); frame {LATE_FRAME} styled {v['styled']:.2f} / unstyled "
        f"{v['unstyled']:.2f} dB ({late_gain:+.2f}, {100 * late_gain / first_gain if first_gain else 0:.0f} % of "
        "frame 0's gain kept)",
        f"- Wall: first load of the LoRA (and the base) {result['load_seconds']:.2f} s, the step on one frame "
        f"{result['call_seconds']:.2f} s (target: --style adds <= 2 s)",
        "",
    ]
    return "\n".join(lines)


def sheet(results: list[dict], rows_per_style: int = 3) -> np.ndarray:
    """first frame | target | LoRA off | LoRA on | frames 5, 10, 15 of the styled video; rows per style."""
    rows = []
    for result in results:
        im = result["_images"]
        for i in range(min(rows_per_style, len(im["frames"]))):
            clip = im["videos"][i]
            rows.append([im["frames"][i], im["targets"][i], im["off"][i], im["on"][i], clip[5], clip[10], clip[15]])
    labels = ["first frame", "target style", "LoRA off", "LoRA on", "video 5", "video 10", "video 15"]
    return contact_sheet(rows, labels, cell=96)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pipeline", default=None, help="SmokeVideoPipeline folder [the shipped model]")
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--n-scenes", type=int, default=20)
    parser.add_argument("--styles", nargs="+", default=None, help="[every style the model ships]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="write every figure (per frame too) as JSON")
    parser.add_argument("--contact-sheet", default=None, help="write the contact sheet PNG")
    parser.add_argument("--strengths", type=float, nargs="+", default=None, help="only sweep these strengths")
    args = parser.parse_args(argv)
    set_torch_threads(args.threads)
    folder = args.pipeline or str(default_pipeline_path())
    pipe = SmokeVideoPipeline.from_pretrained(folder)
    pipe.set_progress_bar_config(disable=True)
    styles = args.styles or pipe.available_styles()
    if not styles:
        raise SystemExit(f"--pipeline: expected a model folder with styles/, got {folder!r} without")
    windows = first_windows(args.data, VideoTruthConfig(split=args.split, n_scenes=args.n_scenes, num_frames=16))
    start = time.perf_counter()
    if args.strengths:
        for name in styles:
            print(sweep(pipe, name, windows, args.strengths, args.seed))
        return 0
    results = [measure_style(pipe, name, windows, args.seed) for name in styles]
    print(
        f"# style step vs the exact styled frame: {os.path.basename(os.path.normpath(folder))}, {len(windows)} "
        f"{args.split} first frames, seed {args.seed}; {platform.node()} {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} thread(s), {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, "
        f"{time.perf_counter() - start:.0f} s\n"
    )
    for result in results:
        print(markdown(result))
    if args.out:
        public = [{k: v for k, v in r.items() if k != "_images"} for r in results]
        atomic_write_text(args.out, json.dumps(public, indent=1))
    if args.contact_sheet:
        write_png(args.contact_sheet, sheet(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
