"""Recolouring a render equals rendering the same density in the other look; prompts and looks follow."""

import dataclasses
import itertools

import numpy as np
import pytest

from smoke_video.eval.colour_match import classify_frame, prompt_colours
from smoke_video.sim.prompt import MotionSummary, make_prompt
from smoke_video.sim.recolour import random_look, recolour_prompt, recolour_render, render_opacity
from smoke_video.sim.render import (
    BACKGROUNDS,
    MIN_CONTRAST,
    SMOKE_COLOURS,
    RenderParams,
    background_image,
    contrast,
    render_smoke,
    smoke_alpha,
)


LOOKS = [
    RenderParams(smoke_colour=c, background=b, gain=3.0, thickness="soft")
    for b, c in itertools.product(sorted(BACKGROUNDS), sorted(SMOKE_COLOURS))
    if contrast(c, b) >= MIN_CONTRAST
]


def _density(seed=0, h=32, w=32):
    """Smooth random blobs of density in [0, 1.5]: thin veils and an opaque core."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w] / h
    rho = sum(
        rng.uniform(0.2, 1.0) * np.exp(-((yy - rng.uniform()) ** 2 + (xx - rng.uniform()) ** 2) / 0.01)
        for _ in range(4)
    )
    return rho.astype(np.float32)


def test_the_opacity_of_every_look_comes_back_within_the_8_bit_rounding():
    rho = _density()
    for look in LOOKS:
        alpha = smoke_alpha(rho, look.gain)
        found = render_opacity(render_smoke(rho, look), look)
        distance = np.linalg.norm(
            np.asarray(SMOKE_COLOURS[look.smoke_colour]) - background_image(look, 32, 32), axis=-1
        )
        assert np.all(np.abs(found - alpha) <= 0.51 / 255 * np.sqrt(3) / distance + 1e-6), look


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recolouring_a_render_is_rendering_the_density_in_the_new_look(seed):
    rng = np.random.default_rng(seed)
    rho = _density(seed)
    for _ in range(20):
        look, new = (LOOKS[i] for i in rng.choice(len(LOOKS), 2))
        recoloured = recolour_render(render_smoke(rho, look), look, new).astype(int)
        direct = render_smoke(rho, new).astype(int)
        assert np.abs(recoloured - direct).max() <= 3, (
            look,
            new,
        )  # 8-bit rounding, amplified by |c' - bg'| / |c - bg|
        assert np.abs(recoloured - direct).mean() < 0.5
        assert classify_frame(recoloured.astype(np.uint8)) == classify_frame(direct.astype(np.uint8))


def test_a_frame_of_another_look_is_refused():
    rho = _density()
    red_on_black = RenderParams(smoke_colour="red", background="black", gain=3.0)
    green_on_black = dataclasses.replace(red_on_black, smoke_colour="green")
    with pytest.raises(ValueError, match="expected a render of green smoke over a black background"):
        render_opacity(render_smoke(rho, red_on_black), green_on_black)
    with pytest.raises(ValueError, match=r"expected a uint8 RGB frame \(H, W, 3\)"):
        render_opacity(render_smoke(rho, red_on_black).astype(np.float32), red_on_black)


def test_the_prompt_names_the_new_look_and_keeps_thickness_and_motion():
    look = RenderParams(smoke_colour="white", background="dark blue to black", gain=3.0, thickness="thin")
    new = dataclasses.replace(look, smoke_colour="red", background="black")
    prompt = make_prompt(look, MotionSummary(family="wind", drift_u=0.3, drift_v=0.0, mean_speed=0.3))
    rewritten = recolour_prompt(prompt, look, new)
    assert rewritten == prompt.replace("white smoke", "red smoke").replace(
        "dark blue to black background", "black background"
    )
    assert rewritten.startswith("thin red smoke ") and prompt_colours(rewritten).background == "black"
    with pytest.raises(ValueError, match="expected a prompt 'thin red smoke <motion>, black background'"):
        recolour_prompt(prompt, new, look)


def test_drawn_looks_contrast_keep_the_opacity_and_cover_the_vocabulary():
    rng = np.random.default_rng(0)
    look = RenderParams(smoke_colour="red", background="black", gain=2.5, thickness="thick")
    drawn = [random_look(rng, look) for _ in range(3000)]
    assert all(contrast(d.smoke_colour, d.background) >= MIN_CONTRAST for d in drawn)
    assert all((d.gain, d.thickness) == (2.5, "thick") for d in drawn)
    assert {(d.smoke_colour, d.background) for d in drawn} == {(x.smoke_colour, x.background) for x in LOOKS}
