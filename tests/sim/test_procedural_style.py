"""sim/procedural_style.py: the styles are deterministic, keep the smoke where it is, and leave bare paper around it."""

import numpy as np
import pytest

from smoke_video.eval.style_fidelity import mask_iou, smoke_mask
from smoke_video.sim.procedural_style import PAPER, STYLES, get_style


def blob_frame(size: int = 64, colour=(0.6, 0.25, 0.15), background=(0.05, 0.05, 0.3)) -> np.ndarray:
    """A soft round red plume on a dark blue vertical gradient, like a render (its ink density stays below 1)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)
    density = np.exp(-(((x - 24.0) / 7.0) ** 2 + ((y - 36.0) / 10.0) ** 2))[..., None]
    shade = np.linspace(1.0, 0.6, size, dtype=np.float32)[:, None, None]
    back = np.asarray(background, np.float32) * shade * np.ones((size, size, 3), np.float32)
    return back * (1.0 - density) + np.asarray(colour, np.float32) * density


@pytest.mark.parametrize("name", sorted(STYLES))
def test_style_is_deterministic_and_in_range(name):
    frame = blob_frame()
    a, b = get_style(name)(frame), get_style(name)(frame.copy())
    assert a.shape == frame.shape and a.dtype == np.float32
    assert np.array_equal(a, b)
    assert a.min() >= 0.0 and a.max() <= 1.0


@pytest.mark.parametrize("name", sorted(STYLES))
def test_style_keeps_the_smoke_where_it_is(name):
    frame = blob_frame()
    styled = get_style(name)(frame)
    assert mask_iou(smoke_mask(styled), smoke_mask(frame)) >= 0.8


@pytest.mark.parametrize("name", sorted(STYLES))
def test_style_leaves_bare_paper_away_from_the_smoke(name):
    frame = blob_frame()
    styled = get_style(name)(frame)
    far = np.zeros(frame.shape[:2], bool)
    far[:, 50:] = True  # 26 px right of the plume's centre: no smoke there
    assert np.abs(styled[far] - PAPER).max() < 0.02


def test_pencil_draws_no_halo_of_the_background_around_the_plume():
    frame = blob_frame()
    styled = get_style("pencil")(frame)
    outside = ~smoke_mask(frame)
    assert np.abs(styled[outside] - PAPER).max(axis=-1).mean() < 0.02


def test_style_refuses_a_bad_frame_and_a_bad_name():
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        get_style("inkwash")(np.zeros((8, 8), np.float32))
    with pytest.raises(ValueError, match="finite float"):
        get_style("pencil")(np.full((8, 8, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="inkwash"):
        get_style("watercolour")
