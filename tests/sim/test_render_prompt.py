"""Render, prompt and masked sketch on synthetic arrays."""

import numpy as np
import pytest

from smoke_video.sim.masked_sketch import dilation_radius, masked_sketch, smoke_mask
from smoke_video.sim.prompt import MotionSummary, direction_word, make_prompt, thickness_word
from smoke_video.sim.render import (
    BACKGROUNDS,
    MIN_CONTRAST,
    SMOKE_COLOURS,
    RenderParams,
    contrast,
    random_render_params,
    render_smoke,
)


def _blob(h=32, w=32, value=5.0):
    """A disc of density `value` in the top-left quadrant."""
    yy, xx = np.mgrid[0:h, 0:w]
    return np.where((yy - 8) ** 2 + (xx - 8) ** 2 <= 16, value, 0.0).astype(np.float32)


def _nearest(rgb, table):
    return min(table, key=lambda name: np.linalg.norm(np.asarray(table[name]) - rgb / 255.0))


def test_render_background_and_smoke_colours():
    params = RenderParams("orange", "dark blue", gain=6.0)
    img = render_smoke(_blob(value=5.0), params)
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    top = np.asarray(BACKGROUNDS["dark blue"][0])
    np.testing.assert_array_equal(img[31, 31], np.round(top * 255))  # no smoke: exactly the background
    np.testing.assert_allclose(img[8, 8] / 255.0, SMOKE_COLOURS["orange"], atol=2 / 255)  # alpha ~ 1 - e^-30
    thin = render_smoke(_blob(value=0.05), params)[8, 8] / 255.0  # translucent: between background and smoke
    assert np.all(np.minimum(top, SMOKE_COLOURS["orange"]) - 1e-2 <= thin)
    assert np.linalg.norm(thin - top) < np.linalg.norm(np.asarray(SMOKE_COLOURS["orange"]) - top)


def test_render_gradient_background_and_bad_input():
    img = render_smoke(np.zeros((16, 8), np.float32), RenderParams("white", "dark blue to black", 3.0))
    assert img[0].mean() > img[-1].mean()  # lighter top, black bottom
    np.testing.assert_array_equal(img[-1], 0)
    with pytest.raises(ValueError, match="NaN"):
        render_smoke(np.full((4, 4), np.nan), RenderParams("white", "black", 1.0))
    with pytest.raises(ValueError, match="smoke_colour"):
        RenderParams("chartreuse", "black", 1.0)
    with pytest.raises(ValueError, match="gain"):
        RenderParams("white", "black", -1.0)


def test_random_render_params_vary_and_keep_contrast():
    rng = np.random.default_rng(0)
    drawn = [random_render_params(rng) for _ in range(200)]
    assert len({p.smoke_colour for p in drawn}) >= 8 and len({p.background for p in drawn}) == len(BACKGROUNDS)
    assert all(contrast(p.smoke_colour, p.background) >= MIN_CONTRAST for p in drawn)
    assert random_render_params(np.random.default_rng(5)) == random_render_params(np.random.default_rng(5))


@pytest.mark.parametrize("seed", range(6))
def test_prompt_names_what_the_render_shows(seed):
    params = random_render_params(np.random.default_rng(seed))
    img = render_smoke(_blob(value=50.0), params)
    prompt = make_prompt(params, MotionSummary("wind", 1.0, 0.0, 1.0))
    assert f" {_nearest(img[8, 8], SMOKE_COLOURS)} smoke" in f" {prompt}"
    assert prompt.endswith(f"{_nearest(img[31, 0], {k: v[1] for k, v in BACKGROUNDS.items()})} background")


def test_prompt_motion_words():
    params = RenderParams("white", "black", gain=6.0)
    words = {
        (1.0, 0.0): "rightward",
        (0.0, 1.0): "upward",
        (-1.0, 1.0): "up and left",
        (0.0, -1.0): "down",
    }
    for (u, v), word in words.items():
        assert direction_word(MotionSummary("wind", u, v, 1.5)) == word
    assert direction_word(MotionSummary("wind", 0.01, 0.0, 1.0)) is None  # drift << speed: no direction
    wind = make_prompt(params, MotionSummary("wind", 1.0, 1.0, 2.0))
    noise = make_prompt(params, MotionSummary("noise", 1.0, 1.0, 2.0))
    assert wind == "thick white smoke drifting up and right, blowing in strong wind, black background"
    assert noise != wind and "turbulent" in noise
    assert "calm" in make_prompt(params, MotionSummary("noise", 0.0, 0.0, 0.0))
    assert (thickness_word(1.6), thickness_word(3.0), thickness_word(7.9)) == ("thin", "soft", "thick")


def test_prompt_words_are_in_the_offline_tokenizer_vocabulary():
    from smoke_video.text import DEFAULT_WORDS

    rng = np.random.default_rng(1)
    for family in ("wind", "noise"):
        for angle in np.linspace(0, 2 * np.pi, 9):
            p = make_prompt(random_render_params(rng), MotionSummary(family, np.cos(angle), np.sin(angle), 1.0))
            assert set(p.replace(",", "").split()) <= set(DEFAULT_WORDS), p


def test_masked_sketch_hides_strokes_where_there_is_no_smoke():
    sketch = np.full((32, 32), 255, np.uint8)
    density = _blob(value=1.0)
    masked = masked_sketch(sketch, density, threshold=0.5, radius=0)
    np.testing.assert_array_equal(masked > 0, density > 0.5)
    grown = masked_sketch(sketch, density, threshold=0.5, radius=2)
    assert grown[8, 8 + 4 + 2] == 255 and grown[8, 8 + 4 + 3] == 0  # the disc (radius 4) grew by exactly 2
    assert np.all(grown[20:, 20:] == 0)  # far from the smoke: erased
    assert np.all(masked_sketch(sketch, np.zeros((32, 32)), 0.1, 3) == 0)  # no smoke, no strokes


def test_masked_sketch_keeps_only_existing_strokes():
    rng = np.random.default_rng(0)
    sketch = np.where(rng.random((24, 24)) < 0.2, 255, 0).astype(np.uint8)
    masked = masked_sketch(sketch, np.ones((24, 24)), threshold=0.5, radius=1)
    np.testing.assert_array_equal(masked, sketch)  # smoke everywhere: nothing erased, nothing added
    assert smoke_mask(np.ones((4, 4)), 2.0, 1).sum() == 0
    assert dilation_radius(384, 400, 0.02) == 8 and dilation_radius(32, 32, 0.02) == 1
    with pytest.raises(ValueError, match="shape"):
        masked_sketch(sketch, np.ones((4, 4)))
    with pytest.raises(ValueError, match="uint8"):
        masked_sketch(sketch.astype(np.float32), np.ones((24, 24)))
