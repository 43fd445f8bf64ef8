"""The canvas's plain functions: sketch and erase mask from an ImageEditor value, and checked uploads."""

import numpy as np
import PIL.Image
import pytest

from smoke_video.pipelines.sketch_input import load_mask, load_sketch
from smoke_video.studio.canvas import EMPTY_CANVAS, read_upload, sketch_for_canvas, sketch_from_editor
from smoke_video.studio.errors import StudioInputError


H, W = 96, 128


def layer(painted: tuple[slice, slice] | None = None, rgb=(0, 0, 0)) -> np.ndarray:
    """A transparent (H, W, 4) layer, opaque `rgb` where `painted`."""
    image = np.zeros((H, W, 4), np.uint8)
    if painted is not None:
        image[painted] = (*rgb, 255)
    return image


WHITE = np.full((H, W, 4), 255, np.uint8)  # the editor's blank canvas once drawn on
STROKE = (slice(40, 44), slice(10, 120))  # a horizontal line
MASK = (slice(0, H), slice(64, W))  # the right half


def test_strokes_on_the_blank_canvas_become_the_sketch():
    sketch, mask = sketch_from_editor({"background": WHITE, "layers": [layer(STROKE), layer()], "composite": None})
    assert sketch.shape == (H, W, 4) and mask is None  # an unpainted mask layer is no mask
    strokes = load_sketch(sketch, H, W)[0, 0].numpy()  # as the pipeline reads it
    assert strokes[STROKE].min() > 0.99 and strokes[:30].max() < 0.01


def test_without_background_the_transparent_layer_is_the_sketch():
    sketch, _ = sketch_from_editor({"background": None, "layers": [layer(STROKE)], "composite": None})
    strokes = load_sketch(sketch, H, W)[0, 0].numpy()
    assert strokes[STROKE].min() > 0.99 and strokes[60:].max() < 0.01


def test_mask_layer_alpha_is_the_erase_mask_whatever_its_colour():
    value = {"background": WHITE, "layers": [layer(STROKE), layer(MASK, rgb=(224, 48, 48))], "composite": None}
    sketch, mask = sketch_from_editor(value)
    assert mask.shape == (H, W) and mask.dtype == np.uint8
    assert (mask[MASK] == 255).all() and (mask[:, :64] == 0).all()
    assert load_mask(mask, H, W)[0, 0, :, 64:].min() == 1.0  # white = erase, by the pipeline's rule
    # the mask does not leak into the sketch (it is only the pipeline's erase input)
    strokes = load_sketch(sketch, H, W)[0, 0].numpy()
    assert strokes[STROKE].min() > 0.99 and strokes[60:].max() < 0.01


def test_strokes_over_an_uploaded_background_keep_both():
    background = WHITE.copy()
    background[70:72, 10:120] = (0, 0, 0, 255)  # the uploaded sketch's own line
    sketch, _ = sketch_from_editor({"background": background, "layers": [layer(STROKE)], "composite": None})
    strokes = load_sketch(sketch, H, W)[0, 0].numpy()
    assert strokes[STROKE].min() > 0.99 and strokes[70:72, 10:120].min() > 0.99


def test_a_layer_of_another_size_is_fitted_to_the_background():
    small = np.zeros((H // 2, W // 2, 4), np.uint8)
    small[20:22, 5:60] = (0, 0, 0, 255)
    sketch, _ = sketch_from_editor({"background": WHITE, "layers": [small], "composite": None})
    strokes = load_sketch(sketch, H, W)[0, 0].numpy()
    assert strokes[40:44, 10:120].max() > 0.99 and strokes[:36].max() < 0.01


@pytest.mark.parametrize(
    "value",
    [
        None,
        {"background": None, "layers": [], "composite": None},
        {"background": WHITE, "layers": [], "composite": None},  # cleared canvas
        {"background": WHITE, "layers": [layer(), layer(MASK)], "composite": None},  # only a mask painted
    ],
)
def test_an_empty_canvas_is_a_readable_error(value):
    with pytest.raises(StudioInputError) as err:
        sketch_from_editor(value)
    assert str(err.value) == EMPTY_CANVAS


def test_a_wrong_value_type_is_named():
    with pytest.raises(StudioInputError, match="expected the editor's value"):
        sketch_from_editor("sketch.png")


def test_read_upload_refuses_what_is_not_an_image(tmp_path):
    (tmp_path / "notes.txt").write_text("not an image")
    (tmp_path / "fake.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 50)
    for name in ("notes.txt", "fake.png"):
        with pytest.raises(StudioInputError, match=f"expected an image file .* got '{name}'"):
            read_upload(tmp_path / name)
    with pytest.raises(StudioInputError, match="cannot be read"):
        read_upload(tmp_path / "missing.png")


def test_read_upload_refuses_huge_images_before_decoding(tmp_path):
    PIL.Image.new("L", (300, 200), 255).save(tmp_path / "big.png")
    with pytest.raises(StudioInputError, match="at most 0.04 megapixels, got 'big.png' of 300x200 pixels"):
        read_upload(tmp_path / "big.png", max_pixels=40_000)
    with pytest.raises(StudioInputError, match="at most 0 MiB, got 'big.png'"):
        read_upload(tmp_path / "big.png", max_bytes=100)
    assert read_upload(tmp_path / "big.png").size == (300, 200)


def test_sketch_for_canvas_shows_what_the_pipeline_will_see(tmp_path):
    image = np.zeros((50, 100), np.uint8)  # white strokes on black, half the canvas's height
    image[24:26, 10:90] = 255
    PIL.Image.fromarray(image).save(tmp_path / "white_on_black.png")
    canvas = sketch_for_canvas(tmp_path / "white_on_black.png", 200, 200)
    assert canvas.shape == (200, 200) and canvas.dtype == np.uint8
    assert canvas[:40].min() == 255 and canvas[160:].min() == 255  # letterboxed: white bands above and below
    assert canvas[95:105, 20:180].min() == 0  # the stroke, now black on white, in the middle
    PIL.Image.new("L", (64, 64), 128).save(tmp_path / "blank.png")
    with pytest.raises(StudioInputError, match="got 'blank.png', which is blank"):
        sketch_for_canvas(tmp_path / "blank.png", 200, 200)
