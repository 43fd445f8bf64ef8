"""Render, prompt and masked sketch on synthetic arrays; prompt words against renders of built scenes."""

import json

import numpy as np
import pytest

from smoke_video.sim import scene_files as sf
from smoke_video.sim.dataset_build import build_dataset
from smoke_video.sim.dataset_config import preset_config
from smoke_video.sim.masked_sketch import dilation_radius, masked_sketch, smoke_mask
from smoke_video.sim.prompt import MotionSummary, coherence, direction_word, make_prompt, motion_verb
from smoke_video.sim.render import (
    BACKGROUNDS,
    MIN_CONTRAST,
    SMOKE_COLOURS,
    THICKNESS_OPACITY,
    RenderParams,
    contrast,
    fit_gain,
    random_render_params,
    render_smoke,
    smoke_alpha,
    smoke_opacity,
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
    assert prompt.startswith(params.thickness)
    assert f" {_nearest(img[8, 8], SMOKE_COLOURS)} smoke" in f" {prompt}"
    assert prompt.endswith(f"{_nearest(img[31, 0], {k: v[1] for k, v in BACKGROUNDS.items()})} background")


def test_prompt_motion_words():
    params = RenderParams("white", "black", gain=6.0, thickness="thick")
    words = {
        (1.0, 0.0): "rightward",
        (0.0, 1.0): "upward",
        (-1.0, 1.0): "up and left",
        (0.0, -1.0): "down",
    }
    for (u, v), word in words.items():
        assert direction_word(MotionSummary("wind", u, v, 1.01 * np.hypot(u, v))) == word
    assert direction_word(MotionSummary("wind", 0.4, 0.0, 1.0)) is None  # drift < half the speed: no direction
    near_boundary = np.radians(22.5 - 5.0)  # 5 degrees from the rightward / up-and-right boundary
    assert direction_word(MotionSummary("wind", np.cos(near_boundary), np.sin(near_boundary), 1.0)) is None
    inside = np.radians(45.0 - 14.0)
    assert direction_word(MotionSummary("wind", np.cos(inside), np.sin(inside), 1.0)) == "up and right"
    drifting = make_prompt(params, MotionSummary("wind", 1.0, 1.0, 1.45))
    assert drifting == "thick white smoke drifting up and right, black background"
    assert make_prompt(params, MotionSummary("noise", 0.0, 0.0, 0.0)) == "thick white smoke swirling, black background"
    assert motion_verb(MotionSummary("noise", 0.8, 0.0, 1.0)) == "flowing"  # between the verbs' ranges
    assert motion_verb(MotionSummary("noise", 0.7, 0.0, 1.0)) == "swirling"
    assert coherence(MotionSummary("wind", 3.0, 4.0, 5.0)) == 1.0


def test_fit_gain_hits_the_opacity_target():
    rng = np.random.default_rng(0)
    density = rng.gamma(0.5, 2.0, size=(10, 24, 24)).astype(np.float32) * (rng.random((10, 24, 24)) < 0.3)
    for target in THICKNESS_OPACITY.values():
        gain = fit_gain(density, target)
        assert smoke_opacity(smoke_alpha(density, gain)) == pytest.approx(target, abs=2e-3)
    assert np.isnan(fit_gain(np.zeros((4, 8, 8)), 0.5))


def _alpha_from_render(rgb: np.ndarray, render: dict) -> np.ndarray:
    """Opacity recovered from a render (F, H, W, 3) uint8, its smoke colour and its solid background."""
    smoke = np.asarray(SMOKE_COLOURS[render["smoke_colour"]])
    bg = np.asarray(BACKGROUNDS[render["background"]][0])
    c = int(np.argmax(np.abs(smoke - bg)))  # the channel with the most contrast
    bg_u8 = np.floor(255.0 * bg[c] + 0.5)  # the background as rendered (no smoke: exactly alpha 0)
    return np.clip((rgb[..., c] - bg_u8) / (255.0 * (smoke[c] - bg[c])), 0.0, 1.0)


def test_prompt_thickness_and_colour_words_follow_the_rendered_scenes(tmp_path):
    cfg = preset_config("tiny", height=32, width=32, n_scenes=12, n_frames=40, clip_start=20, clip_end=40, seed=3)
    build_dataset(cfg, tmp_path, progress=False)
    opacity: dict[str, list[float]] = {word: [] for word in THICKNESS_OPACITY}
    for line in (tmp_path / "manifest.jsonl").read_text().splitlines():
        scene = json.loads(line)
        meta = json.loads((tmp_path / "scenes" / scene["scene"] / "scene.json").read_text())
        render = meta["render_params"]
        if BACKGROUNDS[render["background"]][0] != BACKGROUNDS[render["background"]][1]:
            continue  # gradient background: the recovery above assumes a solid one
        archive = sf.PngArchive(tmp_path / "scenes" / scene["scene"] / "rgb.zip", rgb=True)
        rgb = np.stack([archive.frame(k) for k in range(len(archive))])  # (F, H, W, 3)
        archive.close()
        words = scene["prompt"].split()
        opacity[words[0]].append(smoke_opacity(_alpha_from_render(rgb, render)))
        assert words[1] == render["smoke_colour"] and words[0] == render["thickness"]
        assert scene["prompt"].endswith(f"{render['background']} background")
        corner = rgb[:, 0, 0].astype(float) / 255.0  # the background shows where there is no smoke
        assert _nearest(corner.min(axis=0) * 255.0, {k: v[0] for k, v in BACKGROUNDS.items()}) == render["background"]
    measured = {word: values for word, values in opacity.items() if values}
    assert len(measured) >= 2, measured
    for word, values in measured.items():  # each word's renders sit within 0.05 of its target: gaps >= 0.15
        assert np.max(np.abs(np.asarray(values) - THICKNESS_OPACITY[word])) < 0.05, (word, values)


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
