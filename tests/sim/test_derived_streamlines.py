"""Streamline sketch: tangent to the velocity, seeded at the fastest cells, stopped at walls, rasterised."""

import numpy as np
import pytest

from smoke_video.sim.streamlines import seed_points, streamline_sketch, trace_streamlines


def _image_vortex(h=48, w=64):
    """Image-layout (u right, v up) rotating flow u = -(y - yc), v = (x - xc) (y up), strongest at the rim."""
    cols = np.arange(w)[None, :] - (w - 1) / 2
    up = -(np.arange(h)[:, None] - (h - 1) / 2)
    return (-up * np.ones_like(cols)).astype(np.float32), (cols * np.ones_like(up)).astype(np.float32)


def test_streamlines_are_tangent_to_the_velocity():
    u, v = _image_vortex()
    lines = trace_streamlines(u, v, k=50, step=0.5, max_length=40, separation=0)
    assert len(lines) > 20
    for ln in lines:
        seg = np.diff(ln, axis=0)
        mid = 0.5 * (ln[1:] + ln[:-1])
        # exact velocity of this linear field at the midpoints, in pixel coords (dx, drow) = (u, -v)
        cols = mid[:, 0] - (u.shape[1] - 1) / 2
        up = -(mid[:, 1] - (u.shape[0] - 1) / 2)
        vel = np.stack([-up, -cols], axis=1)
        cos = (seg * vel).sum(1) / (np.linalg.norm(seg, axis=1) * np.linalg.norm(vel, axis=1))
        assert cos.min() > 0.99


def test_streamlines_stay_inside_and_stop_at_the_walls():
    h, w = 32, 40
    u = np.ones((h, w), np.float32)  # uniform rightward flow
    v = np.zeros((h, w), np.float32)
    lines = trace_streamlines(u, v, k=30, step=1.0, max_length=1000)
    for ln in lines:
        assert ln[:, 0].min() >= 0 and ln[:, 0].max() <= w - 1
        assert ln[:, 0].max() > w - 2.5 and ln[:, 0].min() < 1.5  # ran to both walls
        assert np.allclose(ln[:, 1], ln[0, 1])


def test_seeds_are_the_k_fastest_cells():
    rng = np.random.default_rng(0)
    u = rng.random((20, 30)).astype(np.float32)
    v = np.zeros_like(u)
    seeds = seed_points(u, v, 25)
    speeds = u[seeds[:, 1].astype(int), seeds[:, 0].astype(int)]
    assert len(seeds) == 25
    assert speeds.min() >= np.sort(u.ravel())[-25]


def test_sketch_is_uint8_strokes_and_empty_without_motion():
    u, v = _image_vortex()
    sk = streamline_sketch(u, v, out_size=(96, 128), k=100)
    assert sk.dtype == np.uint8 and sk.shape == (96, 128)
    assert sk.max() > 200 and 0.01 < (sk > 0).mean() < 0.9
    assert len(np.unique(sk)) > 2  # anti-aliased edges
    assert not streamline_sketch(np.zeros_like(u), np.zeros_like(v)).any()


def test_stroke_width_scales_with_image_size():
    u, v = _image_vortex()
    small = (streamline_sketch(u, v, out_size=(96, 128), k=20) > 127).mean()
    large = (streamline_sketch(u, v, out_size=(384, 512), k=20) > 127).mean()
    assert large == pytest.approx(small, rel=0.5)


def test_bad_input_is_rejected():
    with pytest.raises(ValueError, match="finite"):
        trace_streamlines(np.full((4, 4), np.nan), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="one shape"):
        trace_streamlines(np.zeros((4, 4)), np.zeros((4, 5)))


def test_seed_lattice_spreads_the_seeds():
    u, v = _image_vortex(256, 256)
    lines = trace_streamlines(u, v, k=30, max_length=5, separation=0)  # default stride 256 // 64 = 4
    seeds = seed_points(u, v, 30, stride=4)
    assert len(lines) == 30
    assert np.all(seeds % 4 == 1)  # lattice offset (stride - 1) // 2
    d = np.linalg.norm(seeds[:, None] - seeds[None, :], axis=-1) + 1e9 * np.eye(len(seeds))
    assert d.min() >= 4
    with pytest.raises(ValueError, match="seed_stride"):
        trace_streamlines(u, v, seed_stride=0)


def test_strokes_keep_apart_and_stay_sparse():
    u, v = _image_vortex(128, 128)
    sep = 1.0 / 16
    lines = trace_streamlines(u, v, k=200, step=1.0, separation=sep)
    assert len(lines) >= 4
    d_test = 0.5 * sep * 128
    for a in range(len(lines)):
        for b in range(a + 1, len(lines)):
            gap = np.linalg.norm(lines[a][:, None] - lines[b][None, :], axis=-1).min()
            assert gap > d_test - 1.5  # coarse occupancy cells: within a step of d_sep / 2
    sparse = (streamline_sketch(u, v, k=200, separation=sep) > 127).mean()
    dense = (streamline_sketch(u, v, k=200, separation=0) > 127).mean()
    assert sparse < 0.25 and sparse < 0.6 * dense


def test_closed_orbits_stop_instead_of_winding_again():
    u, v = _image_vortex(96, 96)
    rows, cols = np.mgrid[0:96, 0:96] - 47.5
    inside = np.hypot(rows, cols) < 30  # solid-body rotation in a disc: fastest on its rim, inside the box
    u, v = u * inside, v * inside
    (line,) = trace_streamlines(u, v, k=1, step=0.5, max_length=10_000, backward=False, seed_stride=1)
    radius = np.linalg.norm(line[0] - 47.5)
    assert 25 < radius < 30
    arc = np.linalg.norm(np.diff(line, axis=0), axis=1).sum()
    assert arc < 1.2 * 2 * np.pi * radius  # about one turn, not 10_000 px of overdrawn circle


def test_converging_strokes_stop_before_they_touch():
    # flow straight towards the centre (a sink: the tracer does not need div = 0): lines seeded
    # apart on the rim all meet in the middle unless a line stops within d_sep / 2 of another
    # (Jobard & Lefer 1997); skipping seeds near earlier lines alone does not keep them apart
    n, sep = 128, 1.0 / 16
    cols = np.arange(n)[None, :] - (n - 1) / 2
    up = -(np.arange(n)[:, None] - (n - 1) / 2)
    u = (-cols * np.ones_like(up)).astype(np.float32)
    v = (-up * np.ones_like(cols)).astype(np.float32)

    def min_gap(lines):
        return min(
            np.linalg.norm(lines[a][:, None] - lines[b][None, :], axis=-1).min()
            for a in range(len(lines))
            for b in range(a + 1, len(lines))
        )

    kept = trace_streamlines(u, v, k=200, step=1.0, separation=sep)
    assert len(kept) >= 8 and min_gap(kept) > 0.5 * sep * n - 1.5
    assert min_gap(trace_streamlines(u, v, k=20, step=1.0, separation=0)) < 1.0  # they would meet
