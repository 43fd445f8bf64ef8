"""Honest outputs: where weights came from travels with a saved pipeline; random weights are said."""

import json
import warnings

import numpy as np
import pytest

from smoke_video import provenance
from smoke_video.pipelines.pipeline_smoke_video import STAGE_LABELS, RandomWeightsWarning, SmokeVideoPipeline


SMALL = {"num_frames": 1, "num_inference_steps": 1, "height": 32, "width": 32, "output_type": "np"}


@pytest.fixture(scope="module")
def pipe():
    return SmokeVideoPipeline.from_preset("tiny", seed=2)


def test_provenance_round_trips_through_save_and_load(pipe, tmp_path):
    assert pipe.provenance == provenance.Provenance("random-preset", {"preset": "tiny", "seed": 2})
    pipe.save_pretrained(tmp_path / "saved")
    record = json.loads((tmp_path / "saved" / provenance.FILE).read_text())
    assert record == {"format": 1, "source": "random-preset", "details": {"preset": "tiny", "seed": 2}}
    loaded = SmokeVideoPipeline.from_pretrained(tmp_path / "saved")
    assert loaded.provenance.is_random  # saving random weights does not make them trained
    # a training script records its run through the same small interface
    provenance.write(tmp_path / "saved", "training-run", script="train_video.py", step=500)
    trained = SmokeVideoPipeline.from_pretrained(tmp_path / "saved")
    assert trained.provenance.source == "training-run" and trained.provenance.details["step"] == 500
    trained.save_pretrained(tmp_path / "resaved")  # and it survives another save
    assert provenance.read(tmp_path / "resaved").source == "training-run"
    (tmp_path / "resaved" / provenance.FILE).unlink()  # a folder without a record: someone's own weights
    assert SmokeVideoPipeline.from_pretrained(tmp_path / "resaved").provenance.source == "user-folder"


def test_a_composed_pipeline_is_random_if_any_stage_is():
    random = provenance.Provenance("random-preset", {"preset": "tiny"})
    run = provenance.Provenance("training-run", {"step": 1})
    assert provenance.combine({"stream": run, "first_frame": run, "video": run}).source == "training-run"
    assert provenance.combine({"stream": run, "first_frame": random, "video": run}).source == "random-preset"
    combined = provenance.combine({"stream": run, "first_frame": run, "video": None})
    assert combined.source == "user-folder" and combined.details["stages"]["video"] == {"source": "unknown"}


def test_pretrained_stages_carry_their_provenance(pipe, tmp_path):
    pipe.stream_pipeline.save_pretrained(tmp_path / "stream")
    provenance.write(tmp_path / "stream", "training-run", script="train_stream_ldm.py")
    composed = SmokeVideoPipeline.from_preset({"preset": "tiny", "pretrained": {"stream": str(tmp_path / "stream")}})
    assert composed.provenance.source == "random-preset"  # two stages are still random
    assert composed.provenance.details["stages"]["stream"]["source"] == "training-run"


def test_the_python_api_warns_once_for_random_weights(pipe):
    sketch = np.zeros((32, 32), np.uint8)
    sketch[4:28, 15:17] = 255
    fresh = SmokeVideoPipeline.from_preset("tiny")
    fresh.set_progress_bar_config(disable=True)
    with pytest.warns(RandomWeightsWarning, match="random weights"):
        fresh(sketch, "white smoke", **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RandomWeightsWarning)  # not twice for one pipeline
        fresh(sketch, "white smoke", **SMALL)


def test_progress_bars_name_their_stage(pipe):
    assert [pipe._stage_pipelines[s]._progress_bar_config["desc"] for s in STAGE_LABELS] == list(STAGE_LABELS.values())
    pipe.set_progress_bar_config(disable=True)  # a user's settings reach every stage and keep the labels
    assert all(
        p._progress_bar_config == {"desc": STAGE_LABELS[s], "disable": True} for s, p in pipe._stage_pipelines.items()
    )
    pipe.set_progress_bar_config(desc="mine")
    assert {p._progress_bar_config["desc"] for p in pipe._stage_pipelines.values()} == {"mine"}
