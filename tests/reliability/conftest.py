"""Fixtures of the reliability suite: a folder of bad files, a small dataset (and broken copies), a saved tiny pipeline."""

import json
import shutil
import signal
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import PIL.Image
import pytest

from smoke_video.cli.main import main


# 32^2, 4 scenes of 20 stored frames (2 in the test split): built once per session in about two seconds.
DATASET_FLAGS = ["--size=32", "--n-scenes=4", "--n-frames=30", "--clip-start=10", "--clip-end=30"]
DATASET_FLAGS += ["--sample-frames=4", "--pairs-per-scene=2", "--val-fraction=0.25", "--test-fraction=0.5"]
DATASET_FLAGS += ["--seed=3", "--quiet"]


def sketch_image(height: int = 48, width: int = 64) -> np.ndarray:
    """Black strokes on white, uint8 (H, W)."""
    image = np.full((height, width), 255, np.uint8)
    points = np.array([[4, height - 6], [width // 3, 8], [2 * width // 3, height // 2], [width - 4, 6]], np.int32)
    cv2.polylines(image, [points], False, 0, 2, cv2.LINE_AA)
    return image


def png_bytes(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def bomb_png(side: int = 40000) -> bytes:
    """A valid-looking PNG whose header claims side x side pixels (a decompression bomb's signature)."""
    data = bytearray(png_bytes(np.zeros((8, 8), np.uint8)))
    ihdr = 8 + 8  # signature, then length + "IHDR"
    data[ihdr : ihdr + 8] = struct.pack(">II", side, side)
    crc = zlib.crc32(bytes(data[ihdr - 4 : ihdr + 13])) & 0xFFFFFFFF
    data[ihdr + 13 : ihdr + 17] = struct.pack(">I", crc)
    return bytes(data)


@pytest.fixture(scope="session")
def bad(tmp_path_factory) -> Path:
    """A folder of good and bad input files, by name."""
    d = tmp_path_factory.mktemp("bad")
    good = sketch_image()
    (d / "good.png").write_bytes(png_bytes(good))
    (d / "text.png").write_text("this is a text file, not an image\n")
    (d / "empty.png").write_bytes(b"")
    full = png_bytes(good)
    (d / "truncated.png").write_bytes(full[: len(full) // 2])
    (d / "bomb.png").write_bytes(bomb_png())
    (d / "dir.png").mkdir()
    strokes = (255 - good).astype(np.float32) / 255.0  # white strokes on black, float in [0, 1]
    PIL.Image.fromarray(strokes, mode="F").save(d / "float.tiff")
    nan = strokes.copy()
    nan[3, 3] = np.nan
    PIL.Image.fromarray(nan, mode="F").save(d / "nan.tiff")
    (d / "blank.png").write_bytes(png_bytes(np.full((48, 64), 255, np.uint8)))
    erase_all = np.full((48, 64), 255, np.uint8)
    (d / "erase_all.png").write_bytes(png_bytes(erase_all))
    (d / "erase_small.png").write_bytes(png_bytes(np.full((10, 10), 255, np.uint8)))
    # stream functions
    rng = np.random.default_rng(0)
    np.save(d / "psi.npy", rng.standard_normal((24, 24)).astype(np.float32))
    np.save(d / "psi_nan.npy", np.full((24, 24), np.nan, np.float32))
    np.save(d / "psi_huge.npy", np.full((24, 24), 1e31, np.float32) * rng.standard_normal((24, 24)).astype(np.float32))
    np.save(d / "psi_4d.npy", np.zeros((2, 3, 4, 5), np.float32))
    np.save(d / "psi_int.npy", np.zeros((24, 24), np.int64))
    np.save(d / "psi_object.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    (d / "psi_png.npy").write_bytes(full)
    (d / "psi_empty.npy").write_bytes(b"")
    # videos
    (d / "random.mp4").write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    np.savez(d / "video.npz", video=rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8))
    (d / "truncated.npz").write_bytes((d / "video.npz").read_bytes()[:500])
    # configs
    (d / "bad.yaml").write_text("unet: {unet2d: [unclosed\n")
    (d / "list.yaml").write_text("- tiny\n- sd15\n")
    (d / "unknown_key.json").write_text(json.dumps({"psi_unet": {"bogus_key": 1}}))
    (d / "unknown_component.json").write_text(json.dumps({"bogus_component": {}}))
    (d / "config.txt").write_text("tiny\n")
    return d


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Path:
    """A small complete dataset (32^2, 4 scenes, 2 of them in the test split)."""
    root = tmp_path_factory.mktemp("dataset") / "data"
    assert main(["build-dataset", f"--out={root}", *DATASET_FLAGS]) == 0
    return root


def first_test_scene(root: Path) -> str:
    """The first test-split scene of a dataset."""
    for line in (root / "manifest.jsonl").read_text().splitlines():
        entry = json.loads(line)
        if entry["split"] == "test":
            return entry["scene"]
    raise AssertionError("no test scene")


@pytest.fixture(scope="session")
def broken_datasets(dataset, tmp_path_factory) -> dict[str, Path]:
    """Copies of `dataset`, each with one fault: a bad zip CRC, a truncated manifest, a corrupt config.json, ..."""
    base = tmp_path_factory.mktemp("broken")
    scene = first_test_scene(dataset)
    out = {}
    for name in ("crc", "sketch_crc", "manifest", "config", "psi_missing", "psi_truncated"):
        root = base / name
        shutil.copytree(dataset, root)
        out[name] = root
    rgb = out["crc"] / "scenes" / scene / "rgb.zip"
    data = bytearray(rgb.read_bytes())
    data[200] ^= 0xFF  # inside the first member's PNG bytes (ZIP_STORED): its CRC no longer matches
    rgb.write_bytes(bytes(data))
    sketch = out["sketch_crc"] / "scenes" / scene / "sketch.zip"
    data = bytearray(sketch.read_bytes())
    data[60] ^= 0xFF  # inside frame 0's PNG (the member header is 39 bytes)
    sketch.write_bytes(bytes(data))
    manifest = out["manifest"] / "manifest.jsonl"
    text = manifest.read_text()
    manifest.write_text(text[: len(text) - 40])  # the last line cut mid-way
    (out["config"] / "config.json").write_text('{"height": 32, "width": ')
    (out["psi_missing"] / "scenes" / scene / "psi.npy").unlink()
    psi = out["psi_truncated"] / "scenes" / scene / "psi.npy"
    psi.write_bytes(psi.read_bytes()[:100])
    return out


@pytest.fixture(scope="session")
def saved_pipeline(tmp_path_factory) -> Path:
    """A tiny random SmokeVideoPipeline saved with save_pretrained."""
    from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline

    folder = tmp_path_factory.mktemp("pipe") / "tiny"
    SmokeVideoPipeline.from_preset("tiny").save_pretrained(folder)
    return folder


@pytest.fixture(scope="session")
def broken_pipelines(saved_pipeline, tmp_path_factory) -> dict[str, Path]:
    """Copies of the saved pipeline, each with one fault."""
    base = tmp_path_factory.mktemp("broken_pipes")
    out = {}
    for name in ("random_bytes", "missing_weights", "missing_component", "bad_index", "no_index"):
        out[name] = base / name
        shutil.copytree(saved_pipeline, out[name])
    weights = next((out["random_bytes"] / "unet").glob("*.safetensors"))
    weights.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    for f in (out["missing_weights"] / "psi_unet").glob("*.safetensors"):
        f.unlink()
    shutil.rmtree(out["missing_component"] / "vae")
    (out["bad_index"] / "model_index.json").write_text("{not json")
    (out["no_index"] / "model_index.json").unlink()
    return out


class Hang(Exception):
    """A case ran past its time limit."""


@pytest.fixture
def time_limit():
    """`with time_limit(s):` raises Hang after s seconds (SIGALRM; a hang is a failure, not a stuck suite)."""
    import contextlib

    @contextlib.contextmanager
    def limit(seconds: int):
        def on_alarm(signum, frame):
            raise Hang(f"no answer within {seconds} s")

        previous = signal.signal(signal.SIGALRM, on_alarm)
        signal.alarm(seconds)
        try:
            yield
        finally:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)

    return limit
