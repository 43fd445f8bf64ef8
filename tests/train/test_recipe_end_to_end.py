"""The shipped cpu recipe end to end at micro size (2 steps a stage), then `generate` and `reproduce --quick` on it."""

import json
import os

import numpy as np
import pytest
import torch

from smoke_video.cli.main import main as cli_main


# The cpu recipe as shipped, shrunk: tiny architecture, 2 optimizer steps a stage, small validations.
MICRO = [
    "model_preset=tiny",
    "stages.*.args.max_train_steps=2",
    "stages.*.args.validation_steps=2",
    "stages.*.args.checkpointing_steps=2",
    "stages.*.args.train_batch_size=2",
    "stages.*.args.lr_warmup_steps=0",
    "stages.video.args.num_validation_windows=2",
    "stages.motion_control_sketch.args.gain_windows=2",
    "stages.motion_control_sketch.args.gain_seeds=[0]",
    "stages.motion_control_psi.args.gain_windows=2",
    "stages.motion_control_psi.args.gain_seeds=[0]",
    "stages.ldm_first_frame.args.sampling_num_inference_steps=3",  # the shipped 100, shrunk like the rest
]


@pytest.fixture(scope="module")
def micro_run(micro_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("recipe_run")
    argv = ["train", "--recipe", "cpu", "--data", str(micro_dataset), "--out", str(out), "--report-samples", "1"]
    argv += [x for item in MICRO for x in ("--set", item)]
    assert cli_main(argv) == 0
    return out


@pytest.mark.slow
def test_cpu_recipe_end_to_end_then_generate(micro_run, micro_dataset, tmp_path, capsys):
    stages = ("ae_psi", "ae_first_frame", "ae_first_frame_decoder", "ldm_stream", "ldm_first_frame", "image_unet")
    stages += ("video", "style_inkwash", "style_pencil", "style_decoder")
    for stage in stages:
        assert (micro_run / stage / "final").is_dir(), stage
    pipeline = micro_run / "pipeline"
    from smoke_video.provenance import absolute_paths_in

    assert absolute_paths_in(pipeline) == []  # stage folders relative to the run, no configs' _name_or_path
    card = (pipeline / "README.md").read_text()
    assert "smoke-video train --recipe cpu" in card and "## Recipe" in card and "wall" in card.lower()
    # each stage's row names the commit it ran at (its train_config.json's, the checkout's when the run began)
    commit = json.loads((micro_run / "ae_first_frame" / "train_config.json").read_text())["_git_commit"]
    commit = (commit or "unknown")[:8]
    assert (
        all(f"| {stage} | " in card for stage in stages)
        and f"| ae_first_frame | train_autoencoder | {commit}, " in card
    )
    # the first-frame stage's recorded sampling defaults reach the assembled pipeline
    index = json.loads((pipeline / "model_index.json").read_text())
    assert index["first_frame_guidance_scale"] == 1.5 and index["first_frame_num_inference_steps"] == 3
    first_frame_args = json.loads((micro_run / "ldm_first_frame" / "final" / "training.json").read_text())["args"]
    assert first_frame_args["recolour_copies"] == 4  # trained on recoloured copies, as shipped
    # the first frame decodes with the fine-tuned decoder, on the first-frame autoencoder's own latent space
    from diffusers import AutoencoderKL

    shipped = AutoencoderKL.from_pretrained(pipeline / "frame_vae").state_dict()
    encoder = AutoencoderKL.from_pretrained(micro_run / "ae_first_frame" / "final").state_dict()
    decoder = AutoencoderKL.from_pretrained(micro_run / "ae_first_frame_decoder" / "final").state_dict()
    assert all(torch.equal(shipped[k], decoder[k]) for k in shipped)
    assert all(torch.equal(shipped[k], encoder[k]) for k in shipped if k.startswith(("encoder.", "quant_conv.")))
    # the style step: the image U-Net as a diffusers img2img base and a LoRA per style, listed in the card
    from diffusers import StableDiffusionImg2ImgPipeline

    base = StableDiffusionImg2ImgPipeline.from_pretrained(pipeline / "style_base")
    base.load_lora_weights(pipeline / "styles" / "inkwash", weight_name="pytorch_lora_weights.safetensors")
    style_vae = base.vae.state_dict()  # the style decoder, on the first frame's own latent space
    tuned = AutoencoderKL.from_pretrained(micro_run / "style_decoder" / "final").state_dict()
    assert all(torch.equal(style_vae[k], tuned[k]) for k in style_vae)
    assert all(torch.equal(style_vae[k], encoder[k]) for k in style_vae if k.startswith(("encoder.", "quant_conv.")))
    assert sorted(p.name for p in (pipeline / "styles").iterdir()) == ["inkwash", "pencil"]
    assert "## Styles" in card and "| inkwash | `inkwash` |" in card and "| pencil | `pencilart` |" in card
    style_args = json.loads((pipeline / "styles" / "pencil" / "training.json").read_text())["args"]
    assert style_args["procedural_style"] == "pencil" and style_args["pipeline"] == "image_unet/final"
    assert json.loads((pipeline / "styles" / "pencil" / "style.json").read_text())["smoke_matte"] == [0.02, 0.1]
    record = json.loads((pipeline / "smoke_video_provenance.json").read_text())
    assert record["source"] == "training-run" and record["details"]["recipe"] == "cpu"
    for name in ("report.md", "loss_curves.png", "samples.png", "samples.mp4"):
        assert (micro_run / "report" / name).is_file(), name
    # a resumed run finds every stage done and trains nothing
    walls = json.loads((micro_run / "walls.json").read_text())
    assembled = (pipeline / "model_index.json").stat().st_mtime_ns
    reported = (micro_run / "report" / "report.md").stat().st_mtime_ns
    assert cli_main(["train", "--recipe", "cpu", "--data", str(micro_dataset), "--out", str(micro_run)]) == 0
    assert json.loads((micro_run / "walls.json").read_text()) == walls
    assert (pipeline / "model_index.json").stat().st_mtime_ns == assembled  # up to date: not rebuilt
    # a stage retrained after the assembly (here: its final/ made newer) makes the pipeline and the report stale
    retrained = micro_run / "ldm_first_frame" / "final" / "training.json"
    later = (micro_run / "report" / "report.md").stat().st_mtime + 10
    os.utime(retrained, (later, later))
    assert cli_main(["train", "--recipe", "cpu", "--data", str(micro_dataset), "--out", str(micro_run)]) == 0
    assert json.loads((micro_run / "walls.json").read_text()) == walls  # nothing trained
    assert (pipeline / "model_index.json").stat().st_mtime_ns != assembled
    assert (micro_run / "report" / "report.md").stat().st_mtime_ns != reported
    sketch = tmp_path / "sketch.png"
    from PIL import Image

    image = np.zeros((32, 32), np.uint8)
    image[8:24, 15:17] = 255
    Image.fromarray(image).save(sketch)
    out = tmp_path / "gen"
    code = cli_main(
        [
            "generate",
            "--sketch",
            str(sketch),
            "--prompt",
            "thick white smoke, black background",
            "--pipeline",
            str(pipeline),
        ]
        + ["--num-frames", "4", "--steps", "2", "--out", str(out), "--contact-sheet"]
        + ["--style", "inkwash", "--style-strength", "0.5"]
    )
    assert code == 0
    settings = json.loads((out / "generate.json").read_text())
    assert settings["style_step"]["strength"] == 0.5 and (out / "styled_first_frame.png").is_file()
    assert settings["trained_weights"] is True and settings["weights"]["source"] == "training-run"
    assert (out / "contact_sheet.png").is_file() and (out / "video.mp4").is_file()


@pytest.mark.slow
def test_reproduce_quick_writes_both_tables_the_figure_and_the_summary(micro_run, micro_dataset, tmp_path):
    out = tmp_path / "repro"
    argv = ["reproduce", "--data", str(micro_dataset), "--runs", str(micro_run), "--out", str(out), "--quick"]
    assert cli_main(argv + ["--num-frames", "4", "--no-train", "--noise-correlation", "0.5"]) == 0
    tables = (out / "tables.md").read_text()
    assert "Table 7.1 layout" in tables and "Table 7.2 layout" in tables and "ground truth" in tables
    for method in ("Ours (shipped defaults)", "Ours as written (OMCM, first frame repeated)", "AnimateDiff"):
        assert f"| {method} |" in tables
    assert "| VidSketch |" in tables
    assert "18.76" in tables  # the paper's PSNR of ours, beside our figure (--quick has no FVD column)
    summary = json.loads((out / "summary.json").read_text())
    # the recipe trains the paper's method as written (motion_control_psi): reproduce puts it beside ours
    assert set(summary["pipelines"]) == {"ours", "ours_paper", "animatediff", "vidsketch"} and summary["seeds"] == [0]
    paper = json.loads((out / "pipelines" / "ours_paper" / "motion_control_adapter" / "config.json").read_text())
    assert paper["condition"] == "psi_image"
    paper_unet = json.loads((out / "pipelines" / "ours_paper" / "unet" / "config.json").read_text())
    assert paper_unet["first_frame_guide"] == "static"  # the first frame repeated, as the dissertation has it
    assert summary["settings"]["noise_correlation"] == 0.5
    for method in ("ours", "ours_paper", "animatediff", "vidsketch"):  # every method sampled alike
        scene = next((out / "generated" / method / "seed-0").glob("*/generate.json"))
        assert json.loads(scene.read_text())["noise_correlation"] == 0.5
    default = tmp_path / "repro_default"  # without the flag: ours' own (the recipe trains at 0.9), for all three
    argv = ["reproduce", "--data", str(micro_dataset), "--runs", str(micro_run), "--out", str(default), "--quick"]
    assert cli_main(argv + ["--num-frames", "2", "--no-train"]) == 0
    assert json.loads((default / "summary.json").read_text())["settings"]["noise_correlation"] == 0.9
    for method in ("ours", "ours_paper", "animatediff", "vidsketch"):
        scene = next((default / "generated" / method / "seed-0").glob("*/generate.json"))
        assert json.loads(scene.read_text())["noise_correlation"] == 0.9
    assert (out / "figure.png").stat().st_size > 0


@pytest.mark.slow
def test_reproduce_joins_given_video_stages_to_ours_and_keeps_psi_from_animatediff(micro_run, micro_dataset, tmp_path):
    out = tmp_path / "given"
    pipeline, video, sketch = (
        micro_run / "pipeline",
        micro_run / "video" / "final",
        micro_run / "motion_control_sketch",
    )
    methods = ["ours", pipeline, "ours_paper", video, "animatediff", pipeline, "vidsketch", sketch / "final"]
    argv = ["reproduce", "--data", str(micro_dataset), "--runs", str(tmp_path / "none"), "--out", str(out), "--quick"]
    for name, folder in zip(methods[::2], methods[1::2], strict=True):
        argv += ["--method", f"{name}={folder}"]
    assert cli_main(argv + ["--num-frames", "2", "--no-train"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["pipelines"]) == {"ours", "ours_paper", "animatediff", "vidsketch"}
    assert summary["pipelines"]["ours"] == str(pipeline)  # a whole pipeline is used as it is
    for name in ("ours_paper", "animatediff", "vidsketch"):  # the others are whole pipelines made in OUT
        assert summary["pipelines"][name] == str(out / "pipelines" / name)
    unet = json.loads((out / "pipelines" / "animatediff" / "unet" / "config.json").read_text())
    assert unet["first_frame_guide"] == "static" and unet["noise_warp"] is False  # nothing of ψ reaches it
    joined = json.loads((out / "pipelines" / "vidsketch" / "motion_control_adapter" / "config.json").read_text())
    assert joined["condition"] == "sketch"  # the given stage's OMCM, on ours' sketch stages
    assert "| Ours as written (OMCM, first frame repeated) |" in (out / "tables.md").read_text()


def test_reproduce_names_a_method_missing_from_runs(micro_dataset, tmp_path, capsys):
    runs = tmp_path / "empty_runs"
    runs.mkdir()
    argv = ["reproduce", "--data", str(micro_dataset), "--runs", str(runs), "--out", str(tmp_path / "o"), "--no-train"]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "--runs: expected finished stages" in err and "vidsketch" in err and "motion_control_sketch" in err
    assert cli_main(argv + ["--noise-correlation", "1"]) == 2
    assert "--noise-correlation: expected a number in [0, 1), got 1.0" in capsys.readouterr().err
