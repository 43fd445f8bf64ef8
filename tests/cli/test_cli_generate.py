"""`smoke-video generate` end to end with tiny random pipelines, its outputs, and its one-line errors."""

import json

import cv2
import numpy as np
import pytest

from smoke_video.cli.main import main


@pytest.fixture(scope="module")
def sketch_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("inputs")
    sketch = np.full((48, 80), 255, np.uint8)  # black strokes on white, another aspect than the pipeline's
    cv2.polylines(sketch, [np.array([[4, 40], [30, 10], [60, 30], [76, 6]], np.int32)], False, 0, 2, cv2.LINE_AA)
    cv2.imwrite(str(folder / "sketch.png"), sketch)
    erase = np.zeros_like(sketch)
    erase[:, 40:] = 255
    cv2.imwrite(str(folder / "erase.png"), erase)
    return folder


FAST = ["--num-frames=4", "--steps=2", "--prompt=thick white smoke, black background", "--pipeline=tiny"]


def test_generate_defaults_to_the_shipped_trained_pipeline(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["generate", "--example=swirl", "--num-frames=4", "--contact-sheet", f"--out={out}"]) == 0
    assert "random weights" not in capsys.readouterr().out
    settings = json.loads((out / "generate.json").read_text())
    assert settings["trained_weights"] is True and settings["weights"]["source"] == "training-run"
    assert settings["prompt"] == "thick white smoke swirling upward, black background"  # the example's prompt
    assert settings["first_frame_scheduler"] == "DDPMScheduler"  # the shipped model's first-frame sampler
    # every sampling default is the shipped model's recorded one (model_index.json), none the CLI's own
    assert (settings["guidance_scale"], settings["psi_guidance_scale"]) == (1.0, 3.0)
    assert (settings["first_frame_guidance_scale"], settings["first_frame_steps"]) == (1.5, 100)
    # the video U-Net's recorded defaults: one step from t = T (its mean residual), 0.6 of that residual
    assert (settings["strength"], settings["noise_warp"]) == (1.0, True)
    assert (settings["steps"], settings["residual_scale"], settings["sketch_steps"]) == (1, 0.6, 25)
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] > 8 * 128  # sketch | psi | first frame | 6 frames
    assert main(["generate", "--example=nope", f"--out={tmp_path / 'x'}"]) == 2
    assert "--example: expected one of" in capsys.readouterr().err
    assert main(["generate", "--example=swirl", "--strength=1.5", f"--out={tmp_path / 'y'}"]) == 2
    assert "--strength: expected a number in [0, 1], got 1.5" in capsys.readouterr().err
    refined = tmp_path / "refined"
    argv = ["generate", "--example=swirl", "--num-frames=4", "--steps=4", "--strength=0.5", "--noise-warp=off"]
    assert main([*argv, "--residual-scale=0.5", f"--out={refined}"]) == 0
    settings = json.loads((refined / "generate.json").read_text())
    assert (settings["strength"], settings["noise_warp"], settings["residual_scale"]) == (0.5, False, 0.5)
    assert main(["generate", "--example=swirl", "--residual-scale=3", f"--out={tmp_path / 'z'}"]) == 2
    assert "--residual-scale: expected a number in [0, 2], got 3.0" in capsys.readouterr().err


def test_generate_writes_video_and_intermediates(sketch_files, tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "gen"
    argv = ["generate", f"--sketch={sketch_files / 'sketch.png'}", f"--erase-mask={sketch_files / 'erase.png'}"]
    assert main([*argv, *FAST, f"--out={out}"]) == 0
    assert "random weights" in capsys.readouterr().out  # a preset is never passed off as a trained model
    video = iio.imread(out / "video.mp4")
    assert video.shape[0] == 4 and video.shape[-1] == 3
    psi = np.load(out / "psi.npy")
    assert psi.ndim == 2 and psi.dtype == np.float32 and np.isfinite(psi).all()
    masked = cv2.imread(str(out / "masked_sketch.png"), cv2.IMREAD_GRAYSCALE)
    assert masked.shape == psi.shape
    assert cv2.imread(str(out / "psi.png")).shape == (*psi.shape, 3)
    assert json.loads((out / "generate.json").read_text())["trained_weights"] is False
    again = tmp_path / "again"
    assert main([*argv, *FAST, f"--out={again}"]) == 0
    assert np.array_equal(np.load(again / "psi.npy"), psi)  # same seed, same result
    assert main([*argv, *FAST, f"--out={tmp_path / 'seed1'}", "--seed=1"]) == 0
    assert not np.array_equal(np.load(tmp_path / "seed1" / "psi.npy"), psi)
    assert json.loads((again / "generate.json").read_text())["noise_correlation"] == 0.0  # the tiny U-Net's own
    assert main([*argv, *FAST, f"--out={tmp_path / 'coupled'}", "--noise-correlation=0.9"]) == 0
    assert json.loads((tmp_path / "coupled" / "generate.json").read_text())["noise_correlation"] == 0.9
    assert not np.array_equal(iio.imread(tmp_path / "coupled" / "video.mp4"), video)  # the noise changed
    assert json.loads((again / "generate.json").read_text())["first_frame_guidance_scale"] == 1.0  # tiny's own
    assert main([*argv, *FAST, f"--out={tmp_path / 'guided'}", "--first-frame-guidance-scale=3"]) == 0
    assert json.loads((again / "generate.json").read_text())["psi_guidance_scale"] == 1.0  # tiny's own
    assert main([*argv, *FAST, f"--out={tmp_path / 'psi_guided'}", "--psi-guidance-scale=2"]) == 0
    assert json.loads((tmp_path / "psi_guided" / "generate.json").read_text())["psi_guidance_scale"] == 2.0
    assert not np.array_equal(np.load(tmp_path / "psi_guided" / "psi.npy"), psi)
    assert json.loads((tmp_path / "guided" / "generate.json").read_text())["first_frame_guidance_scale"] == 3.0
    first = cv2.imread(str(again / "first_frame.png"))
    assert not np.array_equal(cv2.imread(str(tmp_path / "guided" / "first_frame.png")), first)


def test_generate_from_a_saved_pipeline_and_psi_drives_simulate(sketch_files, tmp_path, capsys):
    from smoke_video import provenance
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    saved = SmokeVideoPipeline.from_config("tiny", seed=3)
    saved.register_to_config(first_frame_guidance_scale=2.0)  # a trained first frame's own guidance travels too
    saved.register_to_config(first_frame_num_inference_steps=3)  # and its own steps
    saved.save_pretrained(tmp_path / "pipe")
    out = tmp_path / "gen"
    argv = ["generate", f"--sketch={sketch_files / 'sketch.png'}", *FAST, f"--pipeline={tmp_path / 'pipe'}"]
    assert main([*argv, f"--out={out}"]) == 0
    settings = json.loads((out / "generate.json").read_text())
    assert settings["first_frame_guidance_scale"] == 2.0
    assert settings["first_frame_steps"] == 3 and settings["first_frame_scheduler"] == "DDIMScheduler"
    # saved from a random preset: still random weights, and said so (the record travels with the folder)
    assert settings["trained_weights"] is False
    assert settings["weights"] == {"format": 1, "source": "random-preset", "details": {"preset": "tiny", "seed": 3}}
    assert "random weights" in capsys.readouterr().out
    provenance.write(tmp_path / "pipe", "training-run", script="train_video.py", step=2)  # as a trainer does
    assert main([*argv, f"--out={out}"]) == 0
    settings = json.loads((out / "generate.json").read_text())
    assert settings["trained_weights"] is True and settings["weights"]["source"] == "training-run"
    assert "random weights" not in capsys.readouterr().out
    # the generated psi can guide a physical simulation (Dissertation eq. 5.11-5.12)
    sim = ["simulate", "--size=16", "--frames=3", f"--guide-psi={out / 'psi.npy'}", f"--out={tmp_path / 'sim'}"]
    assert main([*sim, "--quiet"]) == 0


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--num-frames=0"], "--num-frames"),
        (["--steps=0"], "--steps"),
        (["--guidance-scale=nan"], "--guidance-scale"),
        (["--seed=-1"], "--seed"),
        (["--noise-correlation=1"], "--noise-correlation"),
        (["--first-frame-guidance-scale=-1"], "--first-frame-guidance-scale"),
        (["--psi-guidance-scale=inf"], "--psi-guidance-scale"),
        (["--pipeline=no-such-preset"], "--pipeline"),
        (["--erase-mask=/nonexistent.png"], "--erase-mask"),
        (["--out="], "--out"),
        (["--num-frames=64"], "num_frames"),  # the pipeline's own limit, passed on as one line
    ],
)
def test_bad_arguments_are_one_line(sketch_files, tmp_path, capsys, extra, flag, run_cli):
    argv = ["generate", f"--sketch={sketch_files / 'sketch.png'}", "--prompt=smoke", "--steps=1", *extra]
    if not any(a.startswith("--out") for a in extra):
        argv.append(f"--out={tmp_path / 'o'}")
    code, err = run_cli(argv)
    assert code == 2 and err.count("\n") == 1 and flag in err and "Traceback" not in err


def test_missing_sketch_and_pipeline_folder_without_index(tmp_path, capsys, run_cli):
    code, err = run_cli(["generate", "--sketch=/nonexistent.png", "--prompt=smoke"])
    assert code == 2 and "--sketch" in err
    (tmp_path / "empty").mkdir()
    (tmp_path / "s.png").write_bytes(cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes())
    argv = ["generate", f"--sketch={tmp_path / 's.png'}", "--prompt=smoke", f"--pipeline={tmp_path / 'empty'}"]
    code, err = run_cli(argv)
    assert code == 2 and "model_index.json" in err


def test_generate_passes_the_style_through_and_writes_both_first_frames(sketch_files, tiny_styled_model, tmp_path):
    out = tmp_path / "styled"
    argv = ["generate", f"--sketch={sketch_files / 'sketch.png'}", *FAST, f"--pipeline={tiny_styled_model}"]
    style = ["--style=tiny", "--style-strength=0.5", "--style-scale=0.8", "--style-matte=0.02,0.1"]
    assert main([*argv, *style, "--contact-sheet", f"--out={out}"]) == 0
    settings = json.loads((out / "generate.json").read_text())
    assert settings["style"] == "tiny" and settings["style_step"]["strength"] == 0.5
    assert settings["style_step"]["smoke_matte"] == [0.02, 0.1]
    assert settings["style_step"]["lora_scale"] == 0.8 and settings["style_step"]["prompt"] == "sks style smoke"
    styled, plain = cv2.imread(str(out / "styled_first_frame.png")), cv2.imread(str(out / "first_frame.png"))
    assert styled.shape == plain.shape and np.abs(styled.astype(int) - plain).max() > 0
    assert main([*argv, f"--out={tmp_path / 'plain'}"]) == 0
    assert not (tmp_path / "plain" / "styled_first_frame.png").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--style=nope"], "--style: style: expected one of the model's styles ['tiny'] or a folder holding"),
        (["--style=tiny", "--style-strength=0"], "--style-strength: expected a number in (0, 1], got 0.0"),
        (["--style=tiny", "--style-strength=1.5"], "--style-strength: expected a number in (0, 1], got 1.5"),
        (["--style=tiny", "--style-scale=-1"], "--style-scale: expected a number in [0, 10], got -1.0"),
        (["--style-strength=0.5"], "--style-strength/--style-scale/--style-matte: expected --style NAME|FOLDER"),
        (["--style-matte=off"], "--style-strength/--style-scale/--style-matte: expected --style NAME|FOLDER"),
        (["--style=tiny", "--style-matte=0.1"], "--style-matte: expected LOW,HIGH with 0 <= LOW < HIGH <= 1, or off"),
        (["--style=tiny", "--style-matte=0.3,0.1"], "--style-matte: expected LOW,HIGH with 0 <= LOW < HIGH <= 1"),
        (["--style=tiny", "--style-matte=a,b"], "--style-matte: expected LOW,HIGH with 0 <= LOW < HIGH <= 1"),
        (["--style={other}"], "(another architecture?)"),
    ],
)
def test_bad_style_arguments_are_one_line(sketch_files, tiny_styled_model, tmp_path, run_cli, extra, message):
    extra = [e.replace("{other}", str(tiny_styled_model.parent / "other_lora")) for e in extra]
    argv = ["generate", f"--sketch={sketch_files / 'sketch.png'}", *FAST, f"--pipeline={tiny_styled_model}"]
    code, err = run_cli([*argv, *extra, f"--out={tmp_path / 'bad'}"])
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
