"""One rule for image values (sketches, video-pipeline images, evaluated videos) and one sha256 helper."""

import hashlib

import numpy as np
import pytest
import torch

from smoke_video.checksum import sha256_file, sha256_named_files
from smoke_video.eval.video_io import content_digest, to_unit_rgb
from smoke_video.image_range import FLOAT_TOLERANCE, from_signed, to_signed, to_unit_range
from smoke_video.pipelines.sketch_input import decode_images
from smoke_video.pipelines.video_input import rgb_to_tensor


@pytest.mark.parametrize(
    "array, expected",
    [
        (np.array([0, 51, 255], np.uint8), [0.0, 0.2, 1.0]),
        (np.array([0, 65535], np.uint16), [0.0, 1.0]),
        (np.array([False, True]), [0.0, 1.0]),
        (np.array([0.0, 0.25, 1.0], np.float64), [0.0, 0.25, 1.0]),
        (np.array([-0.5 * FLOAT_TOLERANCE, 1.0 + 0.5 * FLOAT_TOLERANCE], np.float32), [0.0, 1.0]),  # clipped
        (np.array([-1.0, 0.0, 1.0], np.float32), [0.0, 0.5, 1.0]),  # diffusers' [-1, 1]
    ],
)
def test_the_rule(array, expected):
    out = to_unit_range(array, "x")
    assert out.dtype == np.float32 and np.allclose(out, expected, atol=1e-6)


def test_to_signed_is_the_inverse_of_from_signed():
    x = torch.tensor([0.0, 0.25, 1.0])
    assert torch.equal(to_signed(x), torch.tensor([-1.0, -0.5, 1.0])) and torch.equal(from_signed(to_signed(x)), x)


@pytest.mark.parametrize(
    "array, message",
    [
        (
            np.array([0.0, 1.5]),
            r"x: expected float values in \[0, 1\] \(or diffusers' \[-1, 1\]\), got range \[0, 1.5\]",
        ),
        (np.array([-2.0, 0.0]), r"got range \[-2, 0\]"),
        (np.array([0.0, np.nan]), "x: expected finite values, got NaN or Inf"),
        (np.array([1, 2], np.int32), "x: expected dtype uint8, uint16, bool or float, got int32"),
    ],
)
def test_the_rule_refuses(array, message):
    with pytest.raises(ValueError, match=message):
        to_unit_range(array, "x")


def test_every_entry_point_reads_a_float_image_alike():
    g = np.random.default_rng(0)
    image = g.uniform(-1.0, 1.0, (8, 8, 3)).astype(np.float32)  # the [-1, 1] convention, channel-last
    expected = (image + 1.0) / 2.0
    assert np.allclose(decode_images(image)[0], expected)  # sketches
    assert np.allclose(rgb_to_tensor(image, "first_frame").permute(1, 2, 0).numpy(), expected)  # video pipeline
    tensor = torch.from_numpy(image).permute(2, 0, 1).to(torch.bfloat16)  # half precision tensors too
    assert np.allclose(rgb_to_tensor(tensor, "first_frame").permute(1, 2, 0).numpy(), expected, atol=1e-2)
    assert np.allclose(to_unit_rgb(image[None], "video")[0], expected)  # evaluation takes [-1, 1] too
    overshoot = np.full((8, 8, 3), 1.0 + 1e-4, np.float32)  # a decoder's rounding above 1 is clipped everywhere
    assert (
        float(rgb_to_tensor(overshoot, "first_frame").max()) == 1.0 == float(to_unit_rgb(overshoot[None], "v").max())
    )


def test_one_sha256_helper(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"x" * (3 << 20))  # several read chunks
    b.write_bytes(b"")
    assert sha256_file(a) == hashlib.sha256(a.read_bytes()).hexdigest()
    expected = hashlib.sha256(b"a.bin\0" + a.read_bytes() + b"b.bin\0").hexdigest()
    assert sha256_named_files([a, b]) == expected
    assert content_digest(a) == sha256_named_files([a])  # the evaluation cache keys keep their formula
