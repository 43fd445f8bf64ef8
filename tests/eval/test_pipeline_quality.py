"""Pipeline quality against its targets: the metrics on known fields, the colour classifier on renders of known
prompts, the sample pairing, and each runner wired so that a perfect stand-in scores its ceiling and the controls
differ; the benchmark script end to end at micro size."""

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from smoke_video.eval import colour_match as cm
from smoke_video.eval.motion_control_quality import psi_image_tensor, video_stage_quality
from smoke_video.eval.pipeline_quality import (
    QualityConfig,
    flow_cosine,
    random_weights_like,
    stream_quality,
    whole_pipeline_quality,
)
from smoke_video.eval.psi_agreement import pearson, velocity_cosine
from smoke_video.eval.quality_run import evaluate_pipeline
from smoke_video.eval.quality_samples import load_samples, partner_indices, spread_indices
from smoke_video.eval.quality_table import QualityRow, markdown_table, rows_json
from smoke_video.image_range import unit_rgb
from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.psi_image import image_flow_from_psi
from smoke_video.sim.dataset_build import build_dataset
from smoke_video.sim.dataset_config import preset_config
from smoke_video.sim.prompt import MotionSummary, make_prompt
from smoke_video.sim.render import BACKGROUNDS, MIN_CONTRAST, SMOKE_COLOURS, RenderParams, contrast, render_smoke


CONFIG = QualityConfig(n_sketches=2, seeds=(0,), num_frames=4, num_inference_steps=1, cost_runs=1)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """4 scenes of 32x32, 2 of them in the test split, video windows at stride 2."""
    root = tmp_path_factory.mktemp("micro")
    cfg = preset_config(
        "tiny",
        height=32,
        width=32,
        n_scenes=4,
        n_frames=24,
        clip_start=6,
        clip_end=22,
        video_fps=16,
        sample_fps=8,
        sample_frames=4,
        pairs_per_scene=2,
        val_fraction=0.0,
        test_fraction=0.5,
        seed=0,
    )
    build_dataset(cfg, root, progress=False)
    return root


@pytest.fixture(scope="module")
def tiny():
    pipe = SmokeVideoPipeline.from_config("tiny")
    pipe.set_progress_bar_config(disable=True)
    return pipe


# ---- ψ agreement ------------------------------------------------------------------------------------------------


def _grid(n=16):
    rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
    return rows, cols


def test_pearson_on_known_fields():
    rows, cols = _grid()
    a = np.sin(rows / 3.0) + 0.1 * cols
    assert pearson(a, 2.0 * a + 3.0) == pytest.approx(1.0)
    assert pearson(a, -a) == pytest.approx(-1.0)
    assert pearson(rows - rows.mean(), cols - cols.mean()) == pytest.approx(0.0, abs=1e-12)  # orthogonal ramps
    assert pearson(a, np.ones_like(a)) == 0.0  # a constant field has no correlation
    batch = pearson(np.stack([a, a]), np.stack([a, -a]))  # (2,): sample by sample
    np.testing.assert_allclose(batch, [1.0, -1.0])
    with pytest.raises(ValueError, match="pearson: expected two fields of one shape"):
        pearson(a, a[:-1])


def test_velocity_cosine_on_known_flows():
    rows, cols = _grid()
    rightward, downward = -rows, cols  # README: ψ = -row moves smoke right; ψ = col moves it down (image rows)
    # ψ sits at each pixel's top-left node with ψ = 0 on the bottom/right walls (README), so the last row and
    # column see the wall: compare the interior
    np.testing.assert_allclose(image_flow_from_psi(rightward)[..., :-1, :-1, 0], 1.0)
    assert velocity_cosine(rightward, 3.0 * rightward) == pytest.approx(
        1.0
    )  # scale free (an offset is not: ψ = 0 on the walls)
    assert velocity_cosine(rightward, -rightward) == pytest.approx(-1.0)

    # ramps are not closed-box flows (ψ = 0 on the walls): the cosine is the whole-field one of the implied flows
    def whole_field_cosine(a, b):
        fa, fb = image_flow_from_psi(a).astype(np.float64), image_flow_from_psi(b).astype(np.float64)
        return float((fa * fb).sum() / np.sqrt((fa * fa).sum() * (fb * fb).sum()))

    diagonal = rightward + downward
    for other in (downward, diagonal):
        assert velocity_cosine(rightward, other) == pytest.approx(whole_field_cosine(rightward, other), abs=1e-9)
    assert velocity_cosine(rightward, np.zeros_like(rows)) == 0.0  # a field at rest


# ---- colour classifier ------------------------------------------------------------------------------------------


def _blob(n=40, peak=1.5, sigma=0.12, centre=(0.6, 0.45)):
    rows, cols = _grid(n)
    return peak * np.exp(-((rows - centre[0] * n) ** 2 + (cols - centre[1] * n) ** 2) / (2 * (sigma * n) ** 2))


def test_background_images_are_the_renderers():
    from smoke_video.sim.render import background_image

    for name, image in cm.background_images(24, 16).items():
        np.testing.assert_allclose(image, background_image(RenderParams("white", name, 1.0), 24, 16))


def test_colour_classifier_reads_renders_of_known_prompts():
    """Every background x contrasting colour x gain the renderer draws, localised smoke: the prompt's words back."""
    motion = MotionSummary("wind", 0.1, 0.2, 0.3)
    rng = np.random.default_rng(0)
    checked = noisy_right = 0
    for background in BACKGROUNDS:
        for colour in SMOKE_COLOURS:
            if contrast(colour, background) < MIN_CONTRAST:
                continue
            for gain in (2.0, 8.0):
                params = RenderParams(colour, background, gain)
                prompt = make_prompt(params, motion)
                assert cm.prompt_colours(prompt) == cm.FrameColours(background, colour), prompt
                frame = render_smoke(_blob(), params)
                assert cm.classify_frame(frame) == cm.FrameColours(background, colour), prompt
                noisy = np.clip(frame + rng.normal(0, 8, frame.shape), 0, 255).astype(np.uint8)
                noisy_right += cm.classify_frame(noisy) == cm.FrameColours(background, colour)
                checked += 1
    assert checked > 100
    assert noisy_right / checked > 0.95


def test_colour_classifier_without_smoke_and_bad_inputs():
    empty = render_smoke(np.zeros((32, 32)), RenderParams("red", "light blue", 3.0))
    assert cm.classify_frame(empty) == cm.FrameColours("light blue", None)
    agreement = cm.colour_agreement([empty], ["soft red smoke drifting upward, gentle, light blue background"])
    assert agreement == {"background": [True], "smoke_colour": [False]}
    with pytest.raises(ValueError, match="prompt_colours: expected a prompt naming one"):
        cm.prompt_colours("a cat on a mat")
    with pytest.raises(ValueError, match="classify_frame: expected an RGB frame"):
        cm.classify_frame(np.zeros((8, 8)))
    assert cm.chance_accuracy() == {"background": 1 / len(BACKGROUNDS), "smoke_colour": 1 / len(SMOKE_COLOURS)}


# ---- pairing, table ------------------------------------------------------------------------------------------


def test_spread_and_partners():
    assert spread_indices(10, 3) == [0, 4, 9] or spread_indices(10, 3) == [0, 5, 9]
    assert spread_indices(3, 20) == [0, 1, 2]
    scenes = ["a", "a", "a", "b", "b", "c"]
    partners = partner_indices(scenes)
    assert all(j != i for i, j in enumerate(partners))
    assert all(scenes[j] != scenes[i] for i, j in enumerate(partners))  # another scene whenever there is one
    one_scene = partner_indices(["a"] * 6)
    assert one_scene == [3, 4, 5, 0, 1, 2]  # the same scene's sample half the list away
    with pytest.raises(ValueError, match="at least 2 samples"):
        partner_indices(["a"])


def test_markdown_table_columns_and_shared_footnotes():
    rows = [
        QualityRow("x", 0.5, 0.0, 0.1, 0.9, "≥ 0.4", True, 4, "same note"),
        QualityRow("y", float("nan"), met=False, note="same note"),
        QualityRow("z", None),
    ]
    table = markdown_table(rows)
    assert table.splitlines()[0] == "| metric | model | floor | baseline | ceiling | target | met? |"
    assert "| x (n=4) [1] | 0.500 | 0.000 | 0.100 | 0.900 | ≥ 0.4 | yes |" in table
    assert "| y [1] | nan | — | — | — | — | **no** |" in table
    assert table.count("same note") == 1
    assert rows_json(rows)[1]["model"] is None


# ---- runners -------------------------------------------------------------------------------------------------------


def test_random_weights_like_keeps_configs_and_changes_weights(tiny):
    floor = random_weights_like(tiny, seed=7)
    assert floor.psi_vae.config == tiny.psi_vae.config and floor.unet.config == tiny.unet.config
    assert floor.tokenizer is tiny.tokenizer and floor.scheduler is tiny.scheduler
    for name in ("psi_unet", "vae", "unet", "motion_control_adapter", "text_encoder"):
        a, b = next(getattr(tiny, name).parameters()), next(getattr(floor, name).parameters())
        assert a.shape == b.shape and not torch.equal(a, b), name
    again = random_weights_like(tiny, seed=7)
    assert torch.equal(next(again.unet.parameters()), next(floor.unet.parameters()))  # seeded


def test_perfect_stream_scores_one_and_the_random_floor_does_not(data, tiny):
    samples = load_samples(data, "sketch_to_psi", "test", 6)
    partners = partner_indices([s["scene"] for s in samples])
    truth = {s["sketch"].numpy().tobytes(): s["psi"] for s in samples}

    def perfect(sketches, **kwargs):  # stands in for pipe.stream_pipeline: the true ψ of each sketch
        return SimpleNamespace(psi=torch.stack([truth[s.numpy().tobytes()] for s in sketches]))

    pipe = SimpleNamespace(stream_pipeline=perfect, psi_vae=tiny.psi_vae)
    rows, raw = stream_quality(pipe, tiny, samples, partners, CONFIG)
    pearson_row, cosine_row = rows
    assert pearson_row.model == pytest.approx(1.0) and cosine_row.model == pytest.approx(1.0)
    assert pearson_row.met and cosine_row.met
    assert pearson_row.floor < 0.9 and cosine_row.floor < 0.9  # random weights
    assert pearson_row.baseline < 0.99  # another scene's ψ
    assert len(raw["pearson"]["model"]) == len(samples) * len(CONFIG.seeds)


def test_motion_controls_differ_and_a_perfect_psi_follower_scores_the_ceiling(data, tiny):
    windows = load_samples(data, "video", "test", 4, sample_frames=CONFIG.num_frames, window_step=1)
    partners = partner_indices([w["scene"] for w in windows])
    images = [psi_image_tensor(w["psi"][0, 0].numpy()) for w in windows]
    for i, j in enumerate(partners):  # the shuffled-ψ control feeds the OMCM a really different ψ image
        assert j != i and float((images[i] - images[j]).abs().mean()) > 0.02
    videos = {im.numpy().tobytes(): unit_rgb(w["video"]).permute(0, 2, 3, 1).numpy() for im, w in zip(images, windows)}

    seen = []

    def follower(prompt, first_frame, psi_images, motion_scale, **kwargs):
        """The ground-truth video of the window whose ψ image it is fed; motion_scale 0 holds frame 0 still."""
        seen.append(kwargs["noise_correlation"])
        video = videos[psi_images[0].numpy().tobytes()]
        return SimpleNamespace(frames=(video if motion_scale else np.repeat(video[:1], len(video), axis=0))[None])

    pipe = SimpleNamespace(video_pipeline=follower, vae=tiny.vae, config=SimpleNamespace(video_guidance_scale=1.0))
    rows, raw = video_stage_quality(pipe, tiny, windows, partners, CONFIG)
    truth = raw["ground_truth"]["flow_cosine"]
    assert raw["model"]["flow_cosine"] == truth  # model = ground truth, so model = ceiling
    assert raw["motion_scale_0"]["flow_cosine"] == [0.0] * len(windows)  # a still video has no motion
    assert raw["shuffled_psi"]["flow_cosine_vs_fed_psi"] == [truth[j] for j in partners]
    assert raw["model"]["frame0_psnr"] == [100.0] * len(windows)  # frame 0 is the conditioning frame (capped)
    motion = rows[0]
    assert motion.model == motion.ceiling and motion.floor is not None and motion.baseline is not None
    assert motion.met == (motion.model >= 0.35 and motion.model - max(motion.baseline, 0.0) >= 0.10)
    assert set(seen) == {None}  # the model's own noise prior unless the config names one
    video_stage_quality(pipe, tiny, windows, partners, dataclasses.replace(CONFIG, noise_correlation=0.3))
    assert seen[-1] == 0.3


def test_flow_cosine_floor_below_ceiling_on_synthetic_smoke():
    """Smoke carried by ψ (the ceiling's kind of video) scores high; still noise (a floor's kind) scores ~0."""
    import cv2

    n, rng = 48, np.random.default_rng(0)
    rows, cols = _grid(n)
    psi = 1.5 * n / (2 * np.pi) * np.sin(2 * np.pi * rows / n)  # a shear flow, 1.5 px/frame at most
    flow = image_flow_from_psi(psi)
    texture = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 1.5)
    frames = [np.clip(0.2 + 1.5 * texture, 0, 1)]
    grid_c, grid_r = cols.astype(np.float32), rows.astype(np.float32)
    for _ in range(7):
        frames.append(cv2.remap(frames[-1], grid_c - flow[..., 0], grid_r - flow[..., 1], cv2.INTER_LINEAR))
    carried = np.repeat(np.stack(frames)[..., None], 3, axis=-1)
    still_noise = np.repeat(rng.random((8, n, n, 1)).astype(np.float32), 3, axis=-1)
    assert flow_cosine(carried, psi[None], CONFIG) > 0.6
    assert abs(flow_cosine(still_noise, psi[None], CONFIG)) < 0.2


def test_whole_pipeline_colour_rows_with_a_pipeline_that_returns_the_true_frame(data, tiny):
    pairs = load_samples(data, "masked_sketch_to_frame", "test", 4)
    partners = partner_indices([p["scene"] for p in pairs])
    truth = {p["masked_sketch"].numpy().tobytes(): unit_rgb(p["first_frame"]).permute(1, 2, 0).numpy() for p in pairs}

    class TruePipeline:  # stands in for SmokeVideoPipeline: the sketch's true frame, held for every video frame
        vae, frame_vae = tiny.vae, tiny.frame_vae

        def __call__(self, sketch, prompt, first_frame_sketch, num_frames, height, width, **kwargs):
            frame = truth[first_frame_sketch[0].numpy().tobytes()]
            return SimpleNamespace(
                psi=np.zeros((1, height, width), np.float32),
                first_frame=frame[None],
                frames=np.repeat(frame[None, None], num_frames, axis=1),
            )

    rows, raw = whole_pipeline_quality(TruePipeline(), tiny, pairs, partners, CONFIG)
    colour_rows = [r for r in rows if "the prompt's" in r.metric]
    assert len(colour_rows) == 4
    for row in colour_rows:
        assert row.model == row.ceiling and row.met  # the true frames' own classification
        assert row.floor in (1 / len(BACKGROUNDS), 1 / len(SMOKE_COLOURS))
    assert min(raw["model"]["frame0_psnr"]) == 100.0


def test_benchmark_script_end_to_end(data, tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "bench_trained_model.py"
    spec = importlib.util.spec_from_file_location("bench_trained_model", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    argv = ["--pipeline", "tiny", "--data", str(data), "--n-sketches", "2", "--seeds", "0", "--steps", "1"]
    argv += ["--num-frames", "3", "--cost-runs", "1", "--out", str(tmp_path / "out")]
    assert bench.main(argv) == 0
    printed = capsys.readouterr().out
    assert "| metric | model | floor | baseline | ceiling | target | met? |" in printed
    assert "random weights" in printed and "```json" in printed
    assert "noise correlation 0 (the model's own)" in printed  # the tiny U-Net samples with independent noise
    assert "first-frame guidance 1 (the model's own), first frame sampled by DDIMScheduler in 1 steps" in printed
    report = json.loads((tmp_path / "out" / "quality.json").read_text())
    metrics = [row["metric"] for row in report["rows"]]
    for expected in (
        "sketch→ψ Pearson",
        "ψ autoencoder",
        "smoke colour",
        "frame 0",
        "optical-flow cosine",
        "G =",
        "generate",
    ):
        assert any(expected in m for m in metrics), expected
    g_row = next(row for row in report["rows"] if row["metric"].startswith("motion control: G"))
    assert g_row["model"] is None and "the OMCM stage logs it" in g_row["note"]
    assert report["pairing"]["video"]["scenes"] == 2
    assert (tmp_path / "out" / "quality.md").read_text().count("| metric |") == 1
    with pytest.raises(SystemExit):
        bench.main(["--pipeline", "tiny", "--data", str(tmp_path), "--n-sketches", "2"])  # not a dataset
    # One section alone (the sketch->ψ stage on more sketches and seeds): its rows only, its time only.
    assert bench.main([*argv, "--only", "sketch->psi", "--psi-guidance-scale", "2"]) == 0
    report = json.loads((tmp_path / "out" / "quality.json").read_text())
    assert {row["metric"].split(" ")[0] for row in report["rows"]} == {"sketch→ψ"}
    assert list(report["seconds"]) == ["load samples", "sketch->psi"] and set(report["raw"]) == {"stream"}
    assert "sketch guidance of ψ 2 (given)" in report["header"]
    with pytest.raises(ValueError, match="sections: expected a non-empty subset"):
        evaluate_pipeline(SmokeVideoPipeline.from_config("tiny"), data, sections=("video",))


def test_first_frame_colour_benchmark_scores_truth_round_trip_and_each_sampler(data, tiny, tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "bench_first_frame_colour.py"
    spec = importlib.util.spec_from_file_location("bench_first_frame_colour", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    tiny.save_pretrained(tmp_path / "pipe")  # a SmokeVideoPipeline folder: its first-frame stage is scored
    argv = ["--stage", str(tmp_path / "pipe"), "--data", str(data), "--n", "3", "--seeds", "0", "1"]
    argv += ["--sampler", "DDPMScheduler:2:1.5", "--sampler", "DDIMScheduler:1:1", "--out", str(tmp_path / "c.json")]
    assert bench.main(argv) == 0
    printed = capsys.readouterr().out
    assert "| true first frames (ceiling) | 1.000 |" in printed  # the renders show their prompt's colour
    assert (
        "samples: DDPMScheduler, 2 steps, guidance 1.5" in printed and "DDIMScheduler, 1 steps, guidance 1" in printed
    )
    rows = json.loads((tmp_path / "c.json").read_text())["rows"]
    assert len(rows) == 4 and all(0.0 <= r["accuracy"] <= 1.0 for r in rows) and len(rows[2]["per_seed"]) == 2
    with pytest.raises(SystemExit):
        bench.main(["--stage", str(tmp_path), "--data", str(data), "--sampler", "NoScheduler:2:1"])


def test_a_guided_stage_reports_which_psi_path_carries_its_motion(data, tiny):
    """With a physics (or advected) guide, motion_scale moves both ψ paths: the ablation rows split them, so the
    guide's motion is never read as the OMCM's."""
    windows = load_samples(data, "video", "test", 4, sample_frames=CONFIG.num_frames, window_step=1)
    partners = partner_indices([w["scene"] for w in windows])
    truth = {id(w): unit_rgb(w["video"]).permute(0, 2, 3, 1).numpy() for w in windows}
    by_frame = {unit_rgb(w["first_frame"]).numpy().tobytes(): truth[id(w)] for w in windows}

    def guide_mover(prompt, first_frame, psi_images, motion_scale, guide_scale=None, **kwargs):
        """Moves as the truth only through its guide (guide_scale, default motion_scale): an OMCM that does nothing."""
        video = by_frame[first_frame[0].numpy().tobytes()]
        moves = motion_scale if guide_scale is None else guide_scale
        return SimpleNamespace(frames=(video if moves else np.repeat(video[:1], len(video), axis=0))[None])

    pipe = SimpleNamespace(
        video_pipeline=guide_mover,
        vae=tiny.vae,
        unet=SimpleNamespace(config=SimpleNamespace(first_frame_guide="physics")),
        config=SimpleNamespace(video_guidance_scale=1.0),
    )
    rows, raw = video_stage_quality(pipe, tiny, windows, partners, CONFIG)
    named = {row.metric: row.model for row in rows}
    assert named[rows[0].metric] > 0.1  # the truth's motion, carried by the guide
    assert named["motion control ablation: the ψ guide alone (OMCM off)"] == pytest.approx(named[rows[0].metric])
    assert named["motion control ablation: OMCM alone (static guide)"] == 0.0  # all of the motion is the guide's
    assert raw["omcm_only"]["flow_cosine"] == [0.0] * len(windows)
