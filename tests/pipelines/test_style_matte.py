"""The style step's smoke matte: the styled frame is its own background wherever the unstyled frame has no smoke."""

import json
import shutil

import pytest
import torch

from smoke_video.pipelines.pipeline_smoke_video import SmokeVideoPipeline
from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.pipelines.style_matte import check_smoke_matte, hold_to_smoke, smoke_matte


def plume(height: int = 16, width: int = 16) -> torch.Tensor:
    """(1, 3, H, W): a flat blue-grey background with one white 4x4 block of smoke at rows 6-9, columns 6-9."""
    frame = torch.empty(1, 3, height, width)
    frame[:] = torch.tensor([0.1, 0.15, 0.3]).view(1, 3, 1, 1)
    frame[:, :, 6:10, 6:10] = 1.0
    return frame


def test_the_matte_is_one_on_the_smoke_and_zero_on_the_background():
    matte = smoke_matte(plume(), 0.02, 0.1)
    assert matte.shape == (1, 1, 16, 16)
    assert torch.all(matte[..., 6:10, 6:10] == 1.0)
    outside = torch.ones(16, 16, dtype=torch.bool)
    outside[6:10, 6:10] = False
    assert torch.all(matte[0, 0][outside] == 0.0)


def test_a_frame_without_smoke_is_all_background():
    flat = plume()
    flat[:] = 0.4
    flat += 0.001 * torch.rand(flat.shape, generator=torch.Generator().manual_seed(0))  # noise, no smoke
    assert float(smoke_matte(flat, 0.02, 0.1).max()) == 0.0


def test_holding_replaces_only_what_lies_outside_the_smoke_by_the_styled_background():
    paper = torch.ones(1, 3, 16, 16)  # the styled frame: white paper, dark ink where the smoke is, and a ring
    paper[:, :, 6:10, 6:10] = 0.2
    ringed = paper.clone()
    ringed[:, :, 5, 5:11] = 0.7  # a faint ring one pixel above the smoke
    held = hold_to_smoke(ringed, plume(), (0.02, 0.1))
    assert torch.allclose(held, paper, atol=1e-4)  # the ring is gone, the ink kept
    assert torch.allclose(hold_to_smoke(paper, plume(), (0.02, 0.1)), paper, atol=1e-4)  # nothing else moves


@pytest.mark.parametrize("value", [(0.1, 0.02), (0.0, 1.5), (float("nan"), 0.1), "0.02,0.1", (0.02,), (True, 0.5)])
def test_a_bad_range_is_one_clear_error(value):
    with pytest.raises(ValueError, match=r"smoke_matte: expected None or two numbers 0 <= low < high <= 1"):
        check_smoke_matte(value)


def test_the_style_step_holds_its_output_to_the_matte(tiny_img2img):
    frame = plume()
    free = LoRAStyleStep(tiny_img2img(), strength=0.6, num_inference_steps=2)
    held = LoRAStyleStep(tiny_img2img(), strength=0.6, num_inference_steps=2, smoke_matte=(0.02, 0.1))
    out_free = free(frame, "smoke", generator=torch.Generator().manual_seed(0))
    out_held = held(frame, "smoke", generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out_held, hold_to_smoke(out_free, frame, (0.02, 0.1)))
    assert torch.allclose(out_held[..., 6:10, 6:10], out_free[..., 6:10, 6:10])
    assert (out_held - out_free).abs().max() > 1e-3  # a random base draws more than the block
    with pytest.raises(ValueError, match="LoRAStyleStep: smoke_matte: expected"):
        LoRAStyleStep(tiny_img2img(), smoke_matte=(0.5, 0.5))


def test_a_style_records_its_matte_and_a_bad_one_names_its_file(tiny_styled_model, tmp_path):
    folder = tmp_path / "model"
    shutil.copytree(tiny_styled_model, folder)
    record_file = folder / "styles" / "tiny" / "style.json"
    record = json.loads(record_file.read_text())
    record_file.write_text(json.dumps({**record, "smoke_matte": [0.02, 0.1]}))
    pipe = SmokeVideoPipeline.from_pretrained(folder)
    assert pipe.load_style("tiny").smoke_matte == (0.02, 0.1)
    assert pipe.load_style("tiny", smoke_matte=None).smoke_matte is None  # the caller's own over the record
    record_file.write_text(json.dumps({**record, "smoke_matte": [0.3, 0.1]}))
    with pytest.raises(ValueError, match=r"styles/tiny/style.json: smoke_matte: expected None or two numbers"):
        pipe.load_style("tiny")
