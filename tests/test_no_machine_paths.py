"""Provenance names no folder of the machine that made it: the shipped model's files and `generate.json`."""

import json
import re
from pathlib import Path

from smoke_video.pretrained import pipeline_path
from smoke_video.provenance import absolute_paths_in, relative_paths
from smoke_video.train.assemble import strip_machine_paths


SHIPPED = Path(pipeline_path()).parent  # smoke_video/pretrained/
# An absolute POSIX path in prose or code: a slash-led path of two or more parts after a space, quote or bracket.
ABSOLUTE_IN_TEXT = re.compile(r"(?:^|[\s\"'`(=\[])(/[\w.-]+/[\w./-]*)", re.MULTILINE)


def test_no_shipped_file_names_an_absolute_path():
    assert absolute_paths_in(SHIPPED) == []
    texts = [p for p in SHIPPED.rglob("*") if p.suffix in (".json", ".md", ".py", ".txt", ".yaml")]
    assert any(p.name == "model_index.json" for p in texts)
    found = [f"{p.relative_to(SHIPPED)}: {m}" for p in texts for m in ABSOLUTE_IN_TEXT.findall(p.read_text())]
    assert found == []
    for config in SHIPPED.rglob("config.json"):
        assert "_name_or_path" not in json.loads(config.read_text()), config


def test_a_default_generate_records_no_absolute_path(tmp_path, monkeypatch):
    from smoke_video.cli.main import main

    monkeypatch.chdir(tmp_path)  # every argument relative, as a user types them
    assert main(["generate", "--example=swirl", "--num-frames=2", "--steps=2", "--out=gen"]) == 0
    settings = json.loads((tmp_path / "gen" / "generate.json").read_text())
    assert settings["trained_weights"] is True and settings["weights"]["source"] == "training-run"
    assert absolute_paths_in(tmp_path / "gen") == []
    assert settings["weights"]["details"]["stages"]["stream"] == "ldm_stream/final"  # relative to the run folder


def test_strip_machine_paths_keeps_weights_and_makes_records_relative(tmp_path):
    run = tmp_path / "runs" / "cpu"
    folder = run / "pipeline.tmp"
    (folder / "unet").mkdir(parents=True)
    weights = b"\x00\x01not really safetensors"
    (folder / "unet" / "diffusion_pytorch_model.safetensors").write_bytes(weights)
    config = {"_class_name": "UNet2DModel", "_name_or_path": str(run / "ldm_stream/final/unet"), "in_channels": 4}
    (folder / "unet" / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
    stages = {"stream": str(run / "ldm_stream" / "final"), "video": str(run / "motion_control_more" / "final")}
    index = {"_class_name": ["x", "SmokeVideoPipeline"], "preset_config": {"preset": "cpu", "pretrained": stages}}
    (folder / "model_index.json").write_text(json.dumps(index))
    (folder / "smoke_video_provenance.json").write_text(json.dumps({"source": "training-run", "details": stages}))
    (folder / "training.json").write_text(json.dumps({"data": str(tmp_path / "data" / "cpu"), "stages": stages}))
    assert len(absolute_paths_in(folder)) == 8  # 1 config, 2 in the index, 2 in the record, 3 in training.json

    strip_machine_paths(folder, run)
    assert absolute_paths_in(folder) == []
    assert (folder / "unet" / "diffusion_pytorch_model.safetensors").read_bytes() == weights
    unet = json.loads((folder / "unet" / "config.json").read_text())
    assert unet == {"_class_name": "UNet2DModel", "in_channels": 4}
    pretrained = json.loads((folder / "model_index.json").read_text())["preset_config"]["pretrained"]
    assert pretrained == {"stream": "ldm_stream/final", "video": "motion_control_more/final"}
    assert json.loads((folder / "training.json").read_text())["data"] == "../../data/cpu"
    assert relative_paths(["cpu", 3, None, {"a": "x/y"}], run) == ["cpu", 3, None, {"a": "x/y"}]  # the rest kept
