"""Shared core: psi colormap conventions, atomic writes, the CLI shell."""

import subprocess
import sys

import numpy as np
import pytest

from smoke_video import __version__
from smoke_video.atomic import atomic_path, atomic_write_text
from smoke_video.cli.main import main
from smoke_video.psi_image import image_flow_from_psi, psi_to_condition_rgb, psi_to_rgb


def test_psi_colormap_signs_and_symmetry():
    psi = np.array([[-2.0, 0.0, 2.0]], dtype=np.float32)
    rgb = psi_to_rgb(psi).astype(int)
    neg, zero, pos = rgb[0]
    assert pos[0] == 255 and pos[2] < 5  # positive -> red
    assert neg[2] == 255 and neg[0] < 140  # negative -> blue/violet
    assert zero[1] == 255  # zero -> middle (green)
    # symmetric: flipping the sign swaps red and blue ends
    assert np.array_equal(psi_to_rgb(-psi)[0, 0], rgb[0, 2])


def test_psi_colormap_rejects_nan():
    with pytest.raises(ValueError, match="finite"):
        psi_to_rgb(np.array([[np.nan]]))


def test_condition_image_normalises_each_field_by_its_own_max():
    rng = np.random.default_rng(0)
    psi = rng.standard_normal((2, 3, 8, 6)).astype(np.float32)
    psi[0, 1] *= 50.0  # one field much stronger than the others: its scale must not leak into its neighbours
    psi[1, 2] = 0.0  # an all-zero field: the colormap's middle
    rgb = psi_to_condition_rgb(psi)
    assert rgb.shape == (2, 3, 8, 6, 3) and rgb.dtype == np.uint8
    for b in range(2):
        for f in range(2):
            np.testing.assert_array_equal(rgb[b, f], psi_to_rgb(psi[b, f]))  # each by its own max
    np.testing.assert_array_equal(psi_to_condition_rgb(psi[0, 1] / 50.0), rgb[0, 1])  # scale-free
    np.testing.assert_array_equal(rgb[1, 2], psi_to_rgb(np.zeros((8, 6))))
    assert not np.array_equal(rgb[0, 0], psi_to_rgb(psi[0, 0], vmax=float(np.abs(psi[0]).max())))
    with pytest.raises(ValueError, match="expected \\(..., H, W\\)"):
        psi_to_condition_rgb(np.zeros(5))


def test_image_flow_from_psi_rigid_rotation():
    # psi = -(x^2 + y^2)/2 (y up) is counter-clockwise rotation u = -y, v = x. psi sits at the
    # pixels' top-left corners (x = col, y = -row); the flow at the pixel centres (col + 0.5, row + 0.5).
    n = 33
    c = n / 2
    rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
    psi = -((cols - c) ** 2 + (c - rows) ** 2) / 2
    x, y = cols + 0.5 - c, c - rows - 0.5
    flow = image_flow_from_psi(psi)
    # image-space flow = (u, -v) = (-y, -x), exact for a quadratic psi away from the implied zero walls
    np.testing.assert_allclose(flow[:-1, :-1, 0], -y[:-1, :-1], atol=1e-4)
    np.testing.assert_allclose(flow[:-1, :-1, 1], -x[:-1, :-1], atol=1e-4)


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_cli_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_console_script_installed():
    out = subprocess.run([sys.executable, "-m", "smoke_video.cli.main", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "smoke-video" in out.stdout


def test_atomic_write_uses_normal_permissions(tmp_path):
    import os

    target = tmp_path / "b.txt"
    atomic_write_text(target, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert (target.stat().st_mode & 0o777) == (0o666 & ~umask)
