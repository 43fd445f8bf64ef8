"""The bad-input survey: every bad input, at the CLI and in the Python API, is one clear error.

CLI: exit code 2, exactly one stderr line `smoke-video CMD: error: ...` that names the argument (or file) and says
what was expected, no traceback, no hang, and nothing published in the output folder.
API: a `ValueError` (`FileNotFoundError` for a missing dataset) whose message names the argument and says
"expected"; never a TypeError from deep inside torch, never a silent NaN.

Run: `pytest tests/reliability -q` (about a minute on 2 idle cores).
"""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch


GEN = ["generate", "--sketch={bad}/good.png", "--prompt=white smoke", "--steps=1", "--num-frames=2", "--pipeline=tiny"]
SIM = ["simulate", "--size=16", "--frames=2", "--quiet"]
BUILD = ["build-dataset", "--size=16", "--n-scenes=1", "--n-frames=6", "--clip-start=1", "--clip-end=5"]
BUILD += ["--sample-frames=2", "--pairs-per-scene=1", "--quiet"]
EVAL = ["eval", "--pred=ours={bad}/preds", "--ref={bad}/refs", "--metrics=psnr,ssim", "--no-progress"]
EVAL_DATA = ["eval", "--pred=gt={data}", "--no-progress"]  # the dataset as the prediction; add its --ref, --metrics

# (id, argv with {placeholders}, text the one error line must contain)
CLI_CASES = [
    # -- unreadable inputs ------------------------------------------------------------------------------------
    ("gen-sketch-text-file", [*GEN, "--sketch={bad}/text.png"], "--sketch"),
    ("gen-sketch-empty-file", [*GEN, "--sketch={bad}/empty.png"], "--sketch"),
    ("gen-sketch-truncated-png", [*GEN, "--sketch={bad}/truncated.png"], "--sketch"),
    ("gen-sketch-decompression-bomb", [*GEN, "--sketch={bad}/bomb.png"], "--sketch"),
    ("gen-sketch-nan-tiff", [*GEN, "--sketch={bad}/nan.tiff"], "finite"),
    ("gen-sketch-directory", [*GEN, "--sketch={bad}/dir.png"], "directory"),
    ("gen-sketch-missing", [*GEN, "--sketch={bad}/nope.png"], "not found"),
    ("gen-sketch-blank", [*GEN, "--sketch={bad}/blank.png"], "empty sketch"),
    ("gen-erase-mask-text", [*GEN, "--erase-mask={bad}/text.png"], "--erase-mask"),
    ("gen-erase-mask-directory", [*GEN, "--erase-mask={bad}/dir.png"], "--erase-mask"),
    ("gen-erase-mask-erases-all", [*GEN, "--erase-mask={bad}/erase_all.png"], "erase_mask"),
    ("gen-erase-mask-other-size", [*GEN, "--erase-mask={bad}/erase_small.png"], "erase_mask"),
    ("sim-guide-psi-png", [*SIM, "--guide-psi={bad}/psi_png.npy"], "--guide-psi"),
    ("sim-guide-psi-empty", [*SIM, "--guide-psi={bad}/psi_empty.npy"], "--guide-psi"),
    ("sim-guide-psi-object", [*SIM, "--guide-psi={bad}/psi_object.npy"], "--guide-psi"),
    ("sim-guide-psi-nan", [*SIM, "--guide-psi={bad}/psi_nan.npy"], "--guide-psi"),
    ("sim-guide-psi-1e31", [*SIM, "--guide-psi={bad}/psi_huge.npy"], "--guide-psi"),
    ("sim-guide-psi-4d", [*SIM, "--guide-psi={bad}/psi_4d.npy"], "--guide-psi"),
    ("sim-guide-psi-int", [*SIM, "--guide-psi={bad}/psi_int.npy"], "--guide-psi"),
    ("sim-guide-psi-directory", [*SIM, "--guide-psi={bad}/dir.png"], "--guide-psi"),
    ("sim-guide-psi-missing", [*SIM, "--guide-psi={bad}/nope.npy"], "--guide-psi"),
    (
        "eval-random-bytes-mp4",
        ["eval", "--pred=ours={bad}/mp4", "--ref={bad}/refs", "--metrics=psnr", "--no-progress"],
        "mp4/v0.mp4",
    ),
    (
        "eval-truncated-npz",
        ["eval", "--pred=ours={bad}/npz", "--ref={bad}/refs", "--metrics=psnr", "--no-progress"],
        "npz/v0.npz",
    ),
    ("eval-psi-png", [*EVAL, "--metrics=physics", "--psi={bad}/psis_png"], "v0.npy"),
    ("eval-psi-nan", [*EVAL, "--metrics=physics", "--psi={bad}/psis_nan"], "finite"),
    ("eval-pred-not-a-dir", ["eval", "--pred=ours={bad}/good.png", "--ref={bad}/refs", "--no-progress"], "--pred"),
    ("eval-pred-no-equals", ["eval", "--pred=ours", "--ref={bad}/refs", "--no-progress"], "NAME=DIR"),
    ("eval-ref-missing", ["eval", "--pred=ours={bad}/preds", "--ref={bad}/nope", "--no-progress"], "--ref"),
    (
        "eval-names-differ",
        ["eval", "--pred=ours={bad}/preds", "--ref={bad}/refs_other", "--metrics=psnr", "--no-progress"],
        "missing",
    ),
    # -- unbounded numbers ------------------------------------------------------------------------------------
    ("sim-dt-1e6", [*SIM, "--dt=1e6"], "--dt"),
    ("sim-dt-nan", [*SIM, "--dt=nan"], "--dt"),
    ("sim-steps-per-frame-1e7", [*SIM, "--steps-per-frame=10000000"], "--steps-per-frame"),
    ("sim-size-0", [*SIM, "--size=0"], "--size"),
    ("sim-size-huge", [*SIM, "--size=100000"], "--size"),
    ("sim-frames-0", [*SIM, "--frames=0"], "--frames"),
    ("sim-frames-huge", [*SIM, "--size=256", "--frames=10000000"], "--frames"),
    ("sim-fps-0", [*SIM, "--fps=0"], "--fps"),
    ("sim-seed-negative", [*SIM, "--seed=-1"], "--seed"),
    ("sim-seed-2**70", [*SIM, f"--seed={2**70}"], "--seed"),
    ("sim-guide-c-nan", [*SIM, "--guide-psi={bad}/psi.npy", "--guide-c=nan"], "--guide-c"),
    ("sim-guide-c-huge", [*SIM, "--guide-psi={bad}/psi.npy", "--guide-c=1e30"], "--guide-c"),
    ("sim-guide-alpha-inf", [*SIM, "--guide-psi={bad}/psi.npy", "--guide-alpha=inf"], "--guide-alpha"),
    ("sim-family-unknown", [*SIM, "--family=storm"], "--family"),
    ("sim-sketch-k-0", [*SIM, "--sketch-k=0"], "--sketch-k"),
    ("sim-size-not-int", [*SIM, "--size=ten"], "--size"),
    ("build-dt-1e6", [*BUILD, "--dt=1e6"], "--dt"),
    ("build-steps-per-frame-1e7", [*BUILD, "--steps-per-frame=10000000"], "--steps-per-frame"),
    ("build-size-huge", [*BUILD, "--size=10000000"], "--size"),
    ("build-n-scenes-0", [*BUILD, "--n-scenes=0"], "--n-scenes"),
    ("build-workers-0", [*BUILD, "--workers=0"], "--workers"),
    ("build-shard-3-of-2", [*BUILD, "--shard=3/2"], "--shard"),
    ("build-shard-text", [*BUILD, "--shard=half"], "--shard"),
    ("build-preset-unknown", [*BUILD, "--preset=huge"], "--preset"),
    ("build-png-level-10", [*BUILD, "--png-level=10"], "--png-level"),
    ("build-fractions-over-1", [*BUILD, "--val-fraction=0.6", "--test-fraction=0.6"], "fraction"),
    ("build-clip-beyond-frames", [*BUILD, "--clip-end=99"], "--clip-end"),
    ("build-seed-negative", [*BUILD, "--seed=-1"], "--seed"),
    ("build-family-unknown", [*BUILD, "--family=storm"], "--family"),
    ("gen-steps-0", [*GEN, "--steps=0"], "--steps"),
    ("gen-steps-1e6", [*GEN, "--steps=1000000"], "--steps"),
    ("gen-num-frames-0", [*GEN, "--num-frames=0"], "--num-frames"),
    ("gen-num-frames-64", [*GEN, "--num-frames=64"], "num_frames"),
    ("gen-guidance-nan", [*GEN, "--guidance-scale=nan"], "--guidance-scale"),
    ("gen-guidance-1e30", [*GEN, "--guidance-scale=1e30"], "--guidance-scale"),
    ("gen-motion-scale-1e30", [*GEN, "--motion-scale=1e30"], "--motion-scale"),
    ("gen-motion-scale-inf", [*GEN, "--motion-scale=inf"], "--motion-scale"),
    ("gen-seed-negative", [*GEN, "--seed=-1"], "--seed"),
    ("gen-seed-2**70", [*GEN, f"--seed={2**70}"], "--seed"),
    ("gen-fps-0", [*GEN, "--fps=0"], "--fps"),
    ("gen-fps-huge", [*GEN, "--fps=100000"], "--fps"),
    ("gen-prompt-empty", [*GEN, "--prompt=  "], "--prompt"),
    ("gen-no-sketch", ["generate", "--prompt=smoke"], "--sketch"),
    ("eval-fvd-resolution-huge", [*EVAL, "--fvd-resolution=100000"], "--fvd-resolution"),
    ("eval-fvd-resolution-small", [*EVAL, "--fvd-resolution=8"], "--fvd-resolution"),
    ("eval-bootstrap-negative", [*EVAL, "--fvd-bootstrap=-1"], "--fvd-bootstrap"),
    ("eval-bootstrap-huge", [*EVAL, "--fvd-bootstrap=1000000000"], "--fvd-bootstrap"),
    ("eval-mask-threshold-nan", [*EVAL, "--mask-threshold=nan"], "--mask-threshold"),
    ("eval-seed-2**70", [*EVAL, f"--seed={2**70}"], "--seed"),
    ("eval-metrics-unknown", [*EVAL, "--metrics=psnr,bleu"], "--metrics"),
    ("eval-device-bogus", [*EVAL, "--device=quantum"], "--device"),
    ("eval-device-cuda-9", [*EVAL, "--device=cuda:9"], "--device"),
    # -- broken model folders and configs ---------------------------------------------------------------------
    ("gen-pipeline-random-bytes-safetensors", [*GEN, "--pipeline={bpipe:random_bytes}"], "safetensors"),
    ("gen-pipeline-missing-safetensors", [*GEN, "--pipeline={bpipe:missing_weights}"], "psi_unet"),
    ("gen-pipeline-missing-component", [*GEN, "--pipeline={bpipe:missing_component}"], "vae"),
    ("gen-pipeline-bad-model-index", [*GEN, "--pipeline={bpipe:bad_index}"], "model_index.json"),
    ("gen-pipeline-no-model-index", [*GEN, "--pipeline={bpipe:no_index}"], "model_index.json"),
    ("gen-pipeline-unknown-preset", [*GEN, "--pipeline=huge"], "--pipeline"),
    ("gen-config-invalid-yaml", [*GEN, "--pipeline={bad}/bad.yaml"], "bad.yaml"),
    ("gen-config-yaml-list", [*GEN, "--pipeline={bad}/list.yaml"], "mapping"),
    ("gen-config-unknown-key", [*GEN, "--pipeline={bad}/unknown_key.json"], "bogus_key"),
    ("gen-config-unknown-component", [*GEN, "--pipeline={bad}/unknown_component.json"], "bogus_component"),
    ("gen-config-wrong-suffix", [*GEN, "--pipeline={bad}/config.txt"], "config.txt"),
    ("eval-i3d-random-bytes", [*EVAL, "--metrics=fvd", "--i3d-weights={bad}/random.mp4"], "random.mp4"),
    ("eval-i3d-missing", [*EVAL, "--metrics=fvd", "--i3d-weights={bad}/nope.pt"], "--i3d-weights"),
    (
        "eval-i3d-torchscript-flag-on-state-dict",
        [*EVAL, "--metrics=fvd", "--i3d-torchscript={bad}/state_dict.pt"],
        "--i3d-torchscript",
    ),
    (
        "eval-i3d-both-flags",
        [*EVAL, "--metrics=fvd", "--i3d-torchscript={bad}/detector.pt", "--i3d-weights={bad}/state_dict.pt"],
        "at most one",
    ),
    (
        "eval-i3d-torchscript-without-opt-in",
        [*EVAL, "--metrics=fvd", "--i3d-weights={bad}/detector.pt"],
        "--i3d-torchscript",
    ),
    # -- broken datasets: the error names the scene and the file ------------------------------------------------
    ("eval-dataset-bad-crc", [*EVAL_DATA, "--ref={broken:crc}", "--metrics=psnr"], "rgb.zip"),
    (
        "eval-dataset-truncated-manifest",
        [*EVAL_DATA, "--ref={broken:manifest}", "--metrics=psnr"],
        "manifest.jsonl: line",
    ),
    ("eval-dataset-psi-missing", [*EVAL_DATA, "--ref={broken:psi_missing}", "--metrics=physics"], "psi.npy"),
    ("eval-dataset-psi-truncated", [*EVAL_DATA, "--ref={broken:psi_truncated}", "--metrics=physics"], "psi.npy"),
    (
        "gen-dataset-bad-crc",
        ["generate", "--dataset={broken:sketch_crc}", "--steps=1", "--num-frames=2"],
        "sketch.zip",
    ),
    ("gen-dataset-truncated-manifest", ["generate", "--dataset={broken:manifest}", "--steps=1"], "line"),
    ("gen-dataset-not-a-dataset", ["generate", "--dataset={bad}", "--steps=1"], "--dataset"),
    ("gen-dataset-unknown-scene", ["generate", "--dataset={data}", "--scenes=s09999", "--steps=1"], "--scenes"),
    ("gen-dataset-with-sketch", ["generate", "--dataset={data}", "--sketch={bad}/good.png", "--steps=1"], "--sketch"),
    ("build-config-differs", [*BUILD, "--out={data}"], "differs in"),
    ("build-config-corrupt", [*BUILD, "--out={broken:config}"], "config.json"),
    # -- output faults: checked before any work ---------------------------------------------------------------
    ("gen-out-is-a-file", [*GEN, "--out={bad}/good.png"], "--out"),
    ("gen-out-under-a-file", [*GEN, "--out={bad}/good.png/sub"], "--out"),
    ("gen-out-empty", [*GEN, "--out="], "--out"),
    ("sim-out-under-a-file", [*SIM, "--out={bad}/good.png/sub"], "--out"),
    ("build-out-under-a-file", [*BUILD, "--out={bad}/good.png/sub"], "--out"),
    ("eval-out-is-a-file", [*EVAL, "--out={bad}/good.png"], "--out"),
    ("eval-out-under-a-file", [*EVAL, "--out={bad}/good.png/sub"], "--out"),
]


@pytest.fixture(scope="module")
def eval_inputs(bad):
    """Reference/prediction/psi folders (and broken variants) for the eval cases, plus I3D files."""
    rng = np.random.default_rng(1)
    for folder in ("refs", "preds", "refs_other", "mp4", "npz", "psis_png", "psis_nan"):
        (bad / folder).mkdir(exist_ok=True)
    for name in ("v0", "v1"):
        video = rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8)
        np.savez(bad / "refs" / f"{name}.npz", video=video)
        np.savez(bad / "preds" / f"{name}.npz", video=video)
        np.savez(bad / "refs_other" / f"x{name}.npz", video=video)
        (bad / "psis_png" / f"{name}.npy").write_bytes((bad / "psi_png.npy").read_bytes())
        np.save(bad / "psis_nan" / f"{name}.npy", np.full((8, 8), np.nan, np.float32))
    (bad / "mp4" / "v0.mp4").write_bytes((bad / "random.mp4").read_bytes())
    np.savez(bad / "mp4" / "v1.npz", video=rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8))
    (bad / "npz" / "v0.npz").write_bytes((bad / "truncated.npz").read_bytes())
    np.savez(bad / "npz" / "v1.npz", video=rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8))
    torch.save({"not": torch.zeros(1)}, bad / "state_dict.pt")

    class Detector(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return x.mean(dim=(2, 3, 4))

    torch.jit.script(Detector()).save(str(bad / "detector.pt"))
    return bad


def _fill(arg: str, bad: Path, out: Path, data: Path, broken: dict, bpipes: dict) -> str:
    for key, folders in (("broken", broken), ("bpipe", bpipes)):
        for name, path in folders.items():
            arg = arg.replace(f"{{{key}:{name}}}", str(path))
    return arg.replace("{bad}", str(bad)).replace("{out}", str(out)).replace("{data}", str(data))


def _tree(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("argv, needle", [pytest.param(a, n, id=i) for i, a, n in CLI_CASES])
def test_cli_bad_input_is_one_clear_line(
    argv, needle, eval_inputs, dataset, broken_datasets, broken_pipelines, tmp_path, run_cli, time_limit, monkeypatch
):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))  # no hub-cache weights
    out = tmp_path / "out"
    args = [_fill(a, eval_inputs, out, dataset, broken_datasets, broken_pipelines) for a in argv]
    if not any(a.startswith("--out=") for a in args) and args[0] != "eval":
        args.append(f"--out={out}")
    if args[0] == "eval" and not any(a.startswith("--out=") for a in args):
        args.append(f"--out={out}")
    watched = [Path(a.split("=", 1)[1]) for a in args if a.startswith(("--out=", "--ref=", "--dataset="))]
    before = {p: _tree(p) for p in watched if p.is_dir()}
    with time_limit(120):
        code, err = run_cli(args)
    lines = err.strip().splitlines()
    assert code == 2, f"exit code {code}, stderr: {err!r}"
    assert len(lines) == 1 and "Traceback" not in err, f"expected one line, got: {err!r}"
    assert lines[0].startswith(f"smoke-video {args[0]}: error: "), lines[0]
    assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"
    assert "expected" in lines[0] or "differs in" in lines[0], f"no 'expected' in {lines[0]!r}"
    for p, files in before.items():  # nothing published into (or changed in) the folders named
        assert _tree(p) == files, f"{p} changed"
    if out not in before:
        assert not out.exists() or _tree(out) == {}, f"{out} holds {sorted(_tree(out))}"


# ---- the Python API --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pipe():
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    p = SmokeVideoPipeline.from_preset("tiny")
    p.set_progress_bar_config(disable=True)
    return p


def _sketch():
    """Black strokes on white, uint8 (48, 64) (as the bad-files fixture's good.png)."""
    image = np.full((48, 64), 255, np.uint8)
    cv2.polylines(image, [np.array([[4, 42], [21, 8], [42, 24], [60, 6]], np.int32)], False, 0, 2, cv2.LINE_AA)
    return image


def first_test_scene(root: Path) -> str:
    return next(
        e["scene"] for e in map(json.loads, (root / "manifest.jsonl").read_text().splitlines()) if e["split"] == "test"
    )


def _call(pipe, **kwargs):
    args = {"num_frames": 2, "num_inference_steps": 1, "output_type": "np", **kwargs}
    sketch = args.pop("sketch", _sketch())
    prompt = args.pop("prompt", "white smoke")
    return pipe(sketch, prompt, **args)


# (id, fn(pipe, bad, data, broken) -> anything, text the ValueError must contain)
API_CASES = [
    ("guidance-nan", lambda p, b, d, x: _call(p, guidance_scale=float("nan")), "guidance_scale"),
    ("guidance-inf", lambda p, b, d, x: _call(p, guidance_scale=float("inf")), "guidance_scale"),
    ("guidance-1e30", lambda p, b, d, x: _call(p, guidance_scale=1e30), "guidance_scale"),
    ("guidance-string", lambda p, b, d, x: _call(p, guidance_scale="7.5"), "guidance_scale"),
    ("motion-scale-inf", lambda p, b, d, x: _call(p, motion_scale=float("inf")), "motion_scale"),
    ("motion-scale-1e30", lambda p, b, d, x: _call(p, motion_scale=1e30), "motion_scale"),
    ("motion-scale-nan", lambda p, b, d, x: _call(p, motion_scale=float("nan")), "motion_scale"),
    ("threshold-2000", lambda p, b, d, x: _call(p, motion_control_timestep_threshold=2000), "threshold"),
    ("num-frames-0", lambda p, b, d, x: _call(p, num_frames=0), "num_frames"),
    ("num-frames-1000", lambda p, b, d, x: _call(p, num_frames=1000), "num_frames"),
    ("num-frames-str", lambda p, b, d, x: _call(p, num_frames="2"), "num_frames"),
    ("steps-0", lambda p, b, d, x: _call(p, num_inference_steps=0), "num_inference_steps"),
    ("steps-1e6", lambda p, b, d, x: _call(p, num_inference_steps=10**6), "num_inference_steps"),
    ("sketch-steps-1e6", lambda p, b, d, x: _call(p, sketch_num_inference_steps=10**6), "num_inference_steps"),
    ("height-4096", lambda p, b, d, x: _call(p, height=4096, width=4096, num_frames=16), "memory"),
    ("height-7", lambda p, b, d, x: _call(p, height=7, width=64), "height"),
    ("width-negative", lambda p, b, d, x: _call(p, height=64, width=-64), "width"),
    ("height-float", lambda p, b, d, x: _call(p, height=64.0, width=64), "height"),
    ("output-type", lambda p, b, d, x: _call(p, output_type="jpeg"), "output_type"),
    ("prompt-none", lambda p, b, d, x: _call(p, prompt=None), "prompt"),
    ("prompt-int", lambda p, b, d, x: _call(p, prompt=123), "prompt"),
    ("prompt-list-length", lambda p, b, d, x: _call(p, prompt=["a", "b"]), "prompt"),
    ("negative-prompt-int", lambda p, b, d, x: _call(p, negative_prompt=5), "negative_prompt"),
    ("latents-shape", lambda p, b, d, x: _call(p, latents=torch.zeros(1, 4, 2, 3, 3)), "latents"),
    ("latents-nan", lambda p, b, d, x: _call(p, latents=torch.full((1, 4, 2, 8, 8), float("nan"))), "latents"),
    ("generator-type", lambda p, b, d, x: _call(p, generator="seed"), "generator"),
    ("sketch-text-file", lambda p, b, d, x: _call(p, sketch=b / "text.png"), "sketch"),
    ("sketch-empty-file", lambda p, b, d, x: _call(p, sketch=str(b / "empty.png")), "sketch"),
    ("sketch-truncated", lambda p, b, d, x: _call(p, sketch=str(b / "truncated.png")), "sketch"),
    ("sketch-bomb", lambda p, b, d, x: _call(p, sketch=str(b / "bomb.png")), "sketch"),
    ("sketch-directory", lambda p, b, d, x: _call(p, sketch=str(b / "dir.png")), "sketch"),
    ("sketch-nan-tiff", lambda p, b, d, x: _call(p, sketch=str(b / "nan.tiff")), "finite"),
    ("sketch-nan-array", lambda p, b, d, x: _call(p, sketch=np.full((32, 32), np.nan, np.float32)), "finite"),
    ("sketch-5d", lambda p, b, d, x: _call(p, sketch=np.zeros((1, 1, 2, 32, 32), np.uint8)), "sketch"),
    ("sketch-dict", lambda p, b, d, x: _call(p, sketch={"a": 1}), "sketch"),
    ("sketch-empty-list", lambda p, b, d, x: _call(p, sketch=[]), "sketch"),
    ("sketch-1x1", lambda p, b, d, x: _call(p, sketch=np.ones((1, 1), np.uint8)), "sketch"),
    ("sketch-int64", lambda p, b, d, x: _call(p, sketch=np.zeros((32, 32), np.int64)), "dtype"),
    ("sketch-range", lambda p, b, d, x: _call(p, sketch=np.full((32, 32), 7.0, np.float32)), "sketch"),
    ("both-masks", lambda p, b, d, x: _call(p, first_frame_sketch=_sketch(), erase_mask=_sketch()), "erase_mask"),
    ("erase-all", lambda p, b, d, x: _call(p, erase_mask=np.full((48, 64), 255, np.uint8)), "erase_mask"),
    ("style-not-callable", lambda p, b, d, x: _call(p, style=3), "style"),
    ("preset-unknown", lambda p, b, d, x: type(p).from_preset("huge"), "preset"),
    ("config-unknown-key", lambda p, b, d, x: type(p).from_preset(str(b / "unknown_key.json")), "bogus_key"),
    ("config-invalid-yaml", lambda p, b, d, x: type(p).from_preset(str(b / "bad.yaml")), "bad.yaml"),
    ("config-not-mapping", lambda p, b, d, x: type(p).from_preset(str(b / "list.yaml")), "mapping"),
    ("config-component-not-dict", lambda p, b, d, x: type(p).from_preset({"unet": 3}), "unet"),
    ("folder-random-bytes", lambda p, b, d, x: type(p).from_pretrained(x["pipes"]["random_bytes"]), "safetensors"),
    (
        "folder-missing-weights",
        lambda p, b, d, x: type(p).from_pretrained(x["pipes"]["missing_weights"]),
        "psi_unet",
    ),
    (
        "folder-missing-component",
        lambda p, b, d, x: type(p).from_pretrained(x["pipes"]["missing_component"]),
        "vae",
    ),
    ("folder-bad-index", lambda p, b, d, x: type(p).from_pretrained(x["pipes"]["bad_index"]), "model_index.json"),
    ("dataset-kind", lambda p, b, d, x: _dataset(d, "optical_flow"), "kind"),
    ("dataset-split", lambda p, b, d, x: _dataset(d, "video", split="holdout"), "split"),
    ("dataset-truncated-manifest", lambda p, b, d, x: _dataset(x["data"]["manifest"], "video"), "line"),
    ("dataset-corrupt-config", lambda p, b, d, x: _dataset(x["data"]["config"], "video"), "config.json"),
    ("dataset-bad-crc", lambda p, b, d, x: _all_items(_dataset(x["data"]["crc"], "video", split="test")), "rgb.zip"),
    (
        "dataset-psi-missing",
        lambda p, b, d, x: _all_items(_dataset(x["data"]["psi_missing"], "video", "test")),
        "psi.npy",
    ),
    (
        "dataset-psi-truncated",
        lambda p, b, d, x: _all_items(_dataset(x["data"]["psi_truncated"], "video", "test")),
        "psi.npy",
    ),
    ("read-video-random-bytes", lambda p, b, d, x: _read_video(b / "random.mp4"), "random.mp4"),
    ("read-video-truncated-npz", lambda p, b, d, x: _read_video(b / "truncated.npz"), "truncated.npz"),
    ("read-psi-png", lambda p, b, d, x: _read_psi(b / "psi_png.npy"), "psi_png.npy"),
    ("read-psi-object", lambda p, b, d, x: _read_psi(b / "psi_object.npy"), "psi_object.npy"),
    ("list-videos-dataset-no-split", lambda p, b, d, x: _list_videos(d), "split"),
    ("i3d-torchscript-no-opt-in", lambda p, b, d, x: _load_i3d(b / "detector.pt"), "--i3d-torchscript"),
    ("write-mp4-float-frames", lambda p, b, d, x: _write_mp4(b, np.zeros((2, 8, 8, 3), np.float32)), "uint8"),
    ("write-mp4-fps-0", lambda p, b, d, x: _write_mp4(b, np.zeros((2, 8, 8, 3), np.uint8), fps=0), "fps"),
    ("provenance-source", lambda p, b, d, x: _provenance("guess"), "source"),
    ("provenance-corrupt", lambda p, b, d, x: _provenance_read(b), "smoke_video_provenance.json"),
    ("dataset-config-dt", lambda p, b, d, x: _dataset_config(dt=float("nan")), "dt"),
    ("dataset-config-height", lambda p, b, d, x: _dataset_config(height=0), "height"),
]


def _dataset(root, kind, split="train"):
    from smoke_video.sim.dataset_reader import SmokeDataset

    return SmokeDataset(root, kind, split)


def _all_items(ds):
    return [ds[i] for i in range(len(ds))]


def _read_video(path):
    from smoke_video.eval.video_io import read_video

    return read_video(path)


def _read_psi(path):
    from smoke_video.eval.video_io import read_psi

    return read_psi(path)


def _list_videos(path):
    from smoke_video.eval.video_io import list_videos

    return list_videos(path)


def _load_i3d(path):
    from smoke_video.eval.i3d import I3DFeatureExtractor
    from smoke_video.eval.weights import WeightsSource

    return I3DFeatureExtractor.load(WeightsSource("I3D (Kinetics-400)", Path(path), "torch hub cache"))


def _write_mp4(folder, frames, fps=8):
    from smoke_video.video_file import write_mp4

    write_mp4(folder / "api_out" / "x.mp4", frames, fps)


def _provenance(source):
    from smoke_video.provenance import Provenance

    return Provenance(source)


def _provenance_read(folder):
    from smoke_video import provenance

    target = folder / "prov"
    target.mkdir(exist_ok=True)
    (target / provenance.FILE).write_text("{half")
    return provenance.read(target)


def _dataset_config(**kwargs):
    from smoke_video.sim.dataset_config import DatasetConfig

    return DatasetConfig(**kwargs)


@pytest.mark.parametrize("fn, needle", [pytest.param(f, n, id=i) for i, f, n in API_CASES])
def test_api_bad_input_is_a_clear_value_error(
    fn, needle, pipe, eval_inputs, dataset, broken_datasets, broken_pipelines, time_limit, monkeypatch
):
    from smoke_video import budget

    monkeypatch.setattr(budget, "available_memory", lambda: 8 << 30)  # the same refusals on any machine
    extra = {"data": broken_datasets, "pipes": broken_pipelines}
    with time_limit(120), pytest.raises(ValueError) as info:
        fn(pipe, eval_inputs, dataset, extra)
    message = str(info.value)
    assert needle in message, f"{needle!r} not in {message!r}"
    assert "expected" in message, f"no 'expected' in {message!r}"
    assert "\n" not in message.strip() or len(message) < 400, f"a long multi-line message: {message!r}"
    assert not (eval_inputs / "api_out").exists() or not any((eval_inputs / "api_out").iterdir())


def test_the_survey_is_wide():
    """The survey covers every input category, with at least 132 inputs."""
    assert len(CLI_CASES) + len(API_CASES) >= 132 and len({c[0] for c in CLI_CASES}) == len(CLI_CASES)
    commands = {c[1][0] for c in CLI_CASES}
    assert commands == {"generate", "simulate", "build-dataset", "eval"}


def test_a_float_tiff_sketch_is_read_not_reported_empty(pipe, bad):
    """A float TIFF in [0, 1] is a valid sketch (its grey levels kept, not clipped to 0/1 and read as empty)."""
    from smoke_video.pipelines.sketch_input import load_sketch

    from_tiff = load_sketch(str(bad / "float.tiff"), 48, 64)
    from_png = load_sketch(str(bad / "good.png"), 48, 64)
    assert torch.allclose(from_tiff, from_png, atol=2 / 255)


def test_the_dataset_survey_names_the_scene(broken_datasets):
    """A bad zip CRC in the middle of training names the scene folder, the archive and the frame."""
    scene = first_test_scene(broken_datasets["crc"])
    with pytest.raises(ValueError) as info:
        _all_items(_dataset(broken_datasets["crc"], "video", "test"))
    assert scene in str(info.value) and "rgb.zip" in str(info.value) and "frame 0" in str(info.value)
    assert os.path.basename(str(broken_datasets["crc"])) in str(info.value)
    assert json.loads((broken_datasets["crc"] / "config.json").read_text())["n_scenes"] == 4
