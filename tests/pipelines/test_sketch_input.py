"""Sketch input normalisation: every accepted type, polarity, alpha, letterbox, and the errors."""

import numpy as np
import PIL.Image
import pytest
import torch

from smoke_video.pipelines.sketch_input import load_mask, load_sketch


def str_path(a: np.ndarray, tmp_path) -> str:
    path = str(tmp_path / "sketch.png")
    PIL.Image.fromarray(255 - a).save(path)
    return path


def strokes(h: int = 30, w: int = 50) -> np.ndarray:
    """White-on-black uint8 sketch (the dataset's convention): a horizontal and a vertical stroke."""
    a = np.zeros((h, w), np.uint8)
    a[10:12, 5:45] = 255
    a[3:27, 30:32] = 255
    return a


REFERENCE = load_sketch(strokes(), 16, 16)


def test_training_convention_and_letterbox():
    x = REFERENCE
    assert x.shape == (1, 1, 16, 16) and x.dtype == torch.float32
    assert float(x.max()) == 1.0 and float(x.min()) == 0.0
    # A 30x50 picture fitted into 16x16 keeps its aspect (16 wide, 10 high): rows outside are padding.
    rows_with_ink = torch.nonzero(x[0, 0].amax(1)).flatten()
    assert rows_with_ink.min() >= 3 and rows_with_ink.max() <= 12
    assert float(x[0, 0, :3].max()) == 0.0 and float(x[0, 0, 13:].max()) == 0.0


@pytest.mark.parametrize(
    "make",
    [
        lambda a, t: 255 - a,  # black on white
        lambda a, t: PIL.Image.fromarray(a),
        lambda a, t: PIL.Image.fromarray(255 - a).convert("RGB"),
        lambda a, t: str_path(a, t),
        lambda a, t: np.repeat(a[..., None], 3, axis=-1),  # (H, W, 3)
        lambda a, t: torch.from_numpy(a).float().div(255)[None],  # (1, H, W) tensor in [0, 1]
        lambda a, t: torch.from_numpy(a).float().div(127.5).sub(1)[None, None].repeat(1, 3, 1, 1),  # [-1, 1], RGB
        lambda a, t: a.astype(bool),
        lambda a, t: a.astype(np.uint16) * 257,
    ],
    ids=[
        "black-on-white",
        "pil-L",
        "pil-RGB-inverted",
        "path",
        "hwc",
        "chw-tensor",
        "tensor-[-1,1]",
        "bool",
        "uint16",
    ],
)
def test_every_input_form_gives_the_same_sketch(make, tmp_path):
    assert torch.allclose(load_sketch(make(strokes(), tmp_path), 16, 16), REFERENCE, atol=1e-5)


@pytest.mark.parametrize("ink", [0, 255], ids=["dark-ink", "light-ink"])
def test_rgba_transparent_background_is_background(ink):
    rgba = np.zeros((30, 50, 4), np.uint8)
    rgba[..., :3] = ink
    rgba[..., 3] = strokes()  # opaque only where the strokes are
    assert torch.allclose(load_sketch(PIL.Image.fromarray(rgba), 16, 16), REFERENCE, atol=1e-5)


def test_gray_levels_are_stretched_and_batches_split():
    faint = (strokes() // 255 * 60 + 100).astype(np.uint8)  # gray strokes (160) on gray (100)
    assert torch.allclose(load_sketch(faint, 16, 16), REFERENCE, atol=1e-5)
    batch = load_sketch([strokes(), 255 - strokes().T], 16, 16)
    assert batch.shape == (2, 1, 16, 16)
    stacked = load_sketch(np.stack([strokes()] * 3)[..., None], 16, 16)  # (B, H, W, 1)
    assert stacked.shape == (3, 1, 16, 16)


def test_downsampling_keeps_thin_strokes():
    a = np.zeros((256, 256), np.uint8)
    a[100, :] = 255  # one-pixel line, 8x too thin for a 32x32 target
    x = load_sketch(a, 32, 32)
    assert float(x.max()) == 1.0 and int((x[0, 0].amax(1) == 1.0).sum()) >= 1


def test_upsampling():
    a = np.zeros((8, 8), np.uint8)
    a[4, 1:7] = 255
    x = load_sketch(a, 32, 64)
    assert x.shape == (1, 1, 32, 64) and float(x.max()) > 0.5


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((20, 20), np.uint8), "empty sketch"),
        (np.full((20, 20), 0.7, np.float32), "empty sketch"),
        (np.where(strokes() > 0, np.nan, 0.0), "NaN"),
        (np.zeros(5), "got shape"),
        (np.zeros((1, 1, 2, 4, 4)), "got shape"),
        (torch.zeros(2, 1, 1, 4, 4), "got shape"),
        (np.zeros((5, 5, 2), np.uint8), "1, 3 or 4 channels"),
        (strokes().astype(np.float32) * 2.0, r"\[0, 1\]"),
        (strokes().astype(np.int64), "dtype"),
        ("definitely/not/a/file.png", "existing image file"),
        (12, "got int"),
        ([], "at least one image"),
    ],
)
def test_bad_sketches_raise_value_error_with_expected_and_got(bad, message):
    with pytest.raises(ValueError, match=message):
        load_sketch(bad, 16, 16)


def test_bad_target_size():
    with pytest.raises(ValueError, match="height and width"):
        load_sketch(strokes(), 0, 16)


def test_erase_mask_rules():
    mask = np.zeros((30, 50), np.uint8)
    mask[:, 25:] = 255  # erase the right half
    m = load_mask(mask, 16, 16)
    assert set(m.unique().tolist()) <= {0.0, 1.0}
    assert float(m[0, 0, 8, 12:].min()) == 1.0 and float(m[0, 0, 8, :4].max()) == 0.0
    rgba = np.zeros((30, 50, 4), np.uint8)
    rgba[..., :3] = 255
    rgba[..., 3] = mask  # white where opaque, transparent = keep
    assert torch.equal(load_mask(PIL.Image.fromarray(rgba), 16, 16), m)
