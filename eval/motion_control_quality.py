"""The video stage on test clips: does frame 0 reproduce the conditioning frame, and does the motion follow ψ?

Each test window (a `video` sample) conditions the video stage exactly as `SmokeVideoPipeline` does: its prompt,
its true first frame, and ONE ψ image - the rainbow image (`psi_to_rgb`, scaled by its own max |ψ|) of the
window's first-frame ψ, which the OMCM sees for every frame. The motion target of every row is the flow that
ψ implies (broadcast over the frame pairs), so model, controls and ground truth are scored against one field:

- model: motion_scale = 1; controls: motion_scale = 0 (the OMCM off), and the shuffled ψ (another window's ψ
  image fed to the OMCM; also scored against the ψ it was fed, which a ψ-following video matches);
- floor: the random-weight pipeline at motion_scale = 1; ceiling: the window's ground-truth video.

The target: cosine ≥ 0.35 and ≥ 0.10 above both controls. Frame 0 is compared with the conditioning
frame (PSNR, every clip ≥ 22 dB); its ceiling is the video VAE's round trip of that frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from smoke_video.eval.pipeline_quality import (
    QualityConfig,
    flow_cosine,
    frame_psnr,
    generator,
    mean,
    reconstruct,
)
from smoke_video.eval.quality_table import QualityRow, at_least
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.psi_image import psi_to_rgb


def psi_image_tensor(psi: np.ndarray) -> torch.Tensor:
    """ψ (H, W) -> its rainbow image (3, H, W) in [0, 1], scaled by its own max |ψ| (the pipeline's rule)."""
    return torch.from_numpy(psi_to_rgb(psi)).permute(2, 0, 1).float() / 255.0


@torch.no_grad()
def run_video_stage(
    pipe: SmokeVideoPipeline,
    prompt: str,
    first_frame: torch.Tensor,
    psi_image: torch.Tensor,
    motion_scale: float,
    seed: int,
    config: QualityConfig,
    psi: np.ndarray | None = None,
    guide_scale: float | None = None,
) -> np.ndarray:
    """One video (F, H, W, 3) in [0, 1] from a (3, H, W) first frame and a (3, H, W) ψ image, both in [0, 1].

    `psi` (H, W), the physical field of the ψ image, feeds a U-Net whose first-frame guide ψ drives (advected or physics);
    `guide_scale` its displacement (default `motion_scale`).
    """
    height, width = first_frame.shape[-2:]
    return pipe.video_pipeline(
        prompt,
        first_frame=first_frame[None],
        psi_images=psi_image[None],
        num_frames=config.num_frames,
        height=height,
        width=width,
        num_inference_steps=config.num_inference_steps,
        guidance_scale=config.guidance_scale,  # None: the video stage's own (the model's video_guidance_scale)
        noise_correlation=config.noise_correlation,
        motion_scale=motion_scale,
        psi=None if psi is None else torch.from_numpy(np.asarray(psi, np.float32))[None],
        guide_scale=guide_scale,
        generator=generator(seed),
        output_type="np",
    ).frames[0]


def video_stage_quality(
    pipe: SmokeVideoPipeline,
    floor: SmokeVideoPipeline,
    windows: list[dict],
    partners: list[int],
    config: QualityConfig,
) -> tuple[list[QualityRow], dict]:
    """Frame-0 PSNR and optical-flow cosine vs ψ of generated test videos, with controls, floor and ceiling."""
    psi0 = [w["psi"][0, 0].numpy() for w in windows]  # (H, W) each: ψ of the conditioning frame
    images = [psi_image_tensor(p) for p in psi0]
    firsts = [unit_rgb(w["first_frame"]) for w in windows]  # (3, H, W) in [0, 1]
    own = list(range(len(windows)))
    runs = {  # name -> (pipeline, motion_scale, guide_scale, index of the window whose ψ (image) is fed)
        "model": (pipe, 1.0, None, own),
        "motion_scale_0": (pipe, 0.0, None, own),
        "shuffled_psi": (pipe, 1.0, None, partners),
        "floor": (floor, 1.0, None, own),
    }
    unet = getattr(pipe, "unet", None)
    guided = unet is not None and getattr(unet.config, "first_frame_guide", "static") in ("advected", "physics")
    if guided:  # ablations: which of the two ψ paths (the OMCM, the guide) carries the motion
        runs["guide_only"] = (pipe, 0.0, 1.0, own)
        runs["omcm_only"] = (pipe, 1.0, 0.0, own)
    raw: dict[str, Any] = {}
    for name, (source, scale, guide_scale, fed) in runs.items():
        cosines, fed_cosines, frame0 = [], [], []
        for seed in config.seeds:
            for i, window in enumerate(windows):
                video = run_video_stage(
                    source, window["prompt"], firsts[i], images[fed[i]], scale, seed, config, psi0[fed[i]], guide_scale
                )
                cosines.append(flow_cosine(video, psi0[i][None], config))
                if fed[i] != i:
                    fed_cosines.append(flow_cosine(video, psi0[fed[i]][None], config))
                frame0.append(float(frame_psnr(torch.from_numpy(video[:1]).permute(0, 3, 1, 2), firsts[i][None])[0]))
        raw[name] = {"flow_cosine": cosines, "frame0_psnr": frame0}
        if fed_cosines:
            raw[name]["flow_cosine_vs_fed_psi"] = fed_cosines
    truth = [unit_rgb(w["video"][: config.num_frames]).permute(0, 2, 3, 1).numpy() for w in windows]  # (F, H, W, 3)
    raw["ground_truth"] = {
        "flow_cosine": [flow_cosine(v, p[None], config) for v, p in zip(truth, psi0)],
        "flow_cosine_per_frame_psi": [
            flow_cosine(v, w["psi"][: config.num_frames, 0].numpy(), config) for v, w in zip(truth, windows)
        ],
    }
    stacked = torch.stack(firsts)  # (N, 3, H, W)
    raw["another_clip_frame0_psnr"] = frame_psnr(stacked[partners], stacked).tolist()
    raw["vae_round_trip_psnr"] = frame_psnr(unit_rgb(reconstruct(pipe.vae, stacked * 2 - 1)), stacked).tolist()

    n = len(windows) * len(config.seeds)
    model, off, shuffled = (mean(raw[k]["flow_cosine"]) for k in ("model", "motion_scale_0", "shuffled_psi"))
    met = at_least(model, 0.35)
    if met is not None:
        met = met and model - off >= 0.10 and model - shuffled >= 0.10
    rows = [
        QualityRow(
            "motion control: optical-flow cosine vs ψ, motion_scale=1",
            model,
            mean(raw["floor"]["flow_cosine"]),
            shuffled,
            mean(raw["ground_truth"]["flow_cosine"]),
            "≥ 0.35 and ≥ 0.10 above shuffled ψ and motion_scale=0",
            met,
            n,
            "video stage from the true first frame and ψ image; DIS flow inside the smoke vs the first frame's ψ; "
            "floor: random weights; baseline: another clip's ψ image fed to the OMCM (shuffled ψ); ceiling: the "
            "ground-truth video (with each frame's own ψ: "
            f"{mean(raw['ground_truth']['flow_cosine_per_frame_psi']):.3f}); videos without visible smoke score 0",
        ),
        QualityRow("motion control: same, motion_scale=0 (control)", off, n=n),
        *(
            [
                QualityRow(
                    "motion control ablation: the ψ guide alone (OMCM off)",
                    mean(raw["guide_only"]["flow_cosine"]),
                    n=n,
                    note="motion_scale scales both ψ paths; these two rows say which of them carries the motion",
                ),
                QualityRow(
                    "motion control ablation: OMCM alone (static guide)", mean(raw["omcm_only"]["flow_cosine"]), n=n
                ),
            ]
            if guided
            else []
        ),
        QualityRow(
            "motion control: shuffled ψ, cosine vs the ψ it was fed",
            mean(raw["shuffled_psi"]["flow_cosine_vs_fed_psi"]),
            n=n,
            note="a video that follows its OMCM input scores high here and low on the shuffled baseline above",
        ),
    ]
    for stat, fn in (("min", min), ("mean", mean)):
        model = fn(raw["model"]["frame0_psnr"])
        rows.append(
            QualityRow(
                f"video frame 0 vs the conditioning frame, PSNR {stat} over clips (dB)",
                model,
                fn(raw["floor"]["frame0_psnr"]),
                fn(raw["another_clip_frame0_psnr"]),
                fn(raw["vae_round_trip_psnr"]),
                "≥ 22 on every clip" if stat == "min" else "",
                at_least(model, 22.0) if stat == "min" else None,
                n,
                "baseline: another test clip's first frame; ceiling: the video VAE's round trip of the frame"
                if stat == "min"
                else "",
            )
        )
    return rows, raw
