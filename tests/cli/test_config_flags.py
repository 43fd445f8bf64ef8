"""One simulator configuration: dataclass fields (help in metadata, None = unset) -> both commands' options."""

import argparse
import dataclasses
import json

import pytest

from smoke_video.cli import build_dataset, simulate
from smoke_video.cli.errors import CLIError
from smoke_video.cli.main import build_parser
from smoke_video.sim.dataset_build import prepare_output
from smoke_video.sim.dataset_config import PRESETS, ConfigError, DatasetConfig, SceneConfig


def _options(command: str) -> dict[str, argparse.Action]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {opt: action for action in sub._actions for opt in action.option_strings}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def test_every_field_documents_itself_and_scene_fields_are_dataset_fields():
    for f in dataclasses.fields(DatasetConfig):
        assert f.metadata.get("help"), f.name
    scene = {f.name for f in dataclasses.fields(SceneConfig)}
    assert scene < {f.name for f in dataclasses.fields(DatasetConfig)}
    assert PRESETS["paper"].scene == SceneConfig(height=384, width=384)


@pytest.mark.parametrize(
    "command, cls, exclude", [("simulate", SceneConfig, ()), ("build-dataset", DatasetConfig, ("preset",))]
)
def test_both_commands_generate_their_options_from_the_dataclasses(command, cls, exclude):
    options = _options(command)
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        action = options[_flag(f.name)]
        assert action.help.startswith(f.metadata["help"].replace("%", "%%"))  # the help is the field's
    if command == "simulate":  # and nothing else of the dataset leaks into the one-scene command
        dataset_only = {_flag(f.name) for f in dataclasses.fields(DatasetConfig)}
        dataset_only -= {_flag(f.name) for f in dataclasses.fields(SceneConfig)} | {"--seed"}  # --seed: the scene's
        assert dataset_only and not dataset_only & set(options)


def _args(command: str, argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args([command, *argv])


def test_none_means_unset_and_random_spells_it_on_the_command_line():
    assert SceneConfig().dt is None and SceneConfig().family is None and DatasetConfig().dt is None
    assert simulate.scene_config(_args("simulate", ["--family", "random"])).family is None
    assert simulate.scene_config(_args("simulate", ["--family", "wind", "--dt", "0.5"])) == SceneConfig(
        family="wind", dt=0.5
    )
    cfg = build_dataset.resolve_config(_args("build-dataset", ["--preset", "paper", "--size", "32", "--width", "48"]))
    assert (cfg.height, cfg.width, cfg.n_scenes) == (32, 48, 580)  # the preset, then --size, then --width
    with pytest.raises(CLIError, match=r"^--size: expected an integer >= 8, got 4"):
        simulate.scene_config(_args("simulate", ["--size", "4"]))
    with pytest.raises(CLIError, match=r"^--height: expected an integer >= 8"):
        build_dataset.resolve_config(_args("build-dataset", ["--size", "16", "--height", "4"]))
    with pytest.raises(CLIError, match=r"^--dt: expected a time step in \(0, "):
        simulate.scene_config(_args("simulate", ["--dt", "0"]))


def test_older_config_files_read_the_same(tmp_path):
    legacy = {**DatasetConfig().to_dict(), "dt": 0.0, "family": "random"}  # before None meant unset
    assert DatasetConfig.from_dict(legacy) == DatasetConfig()
    (tmp_path / "config.json").write_text(json.dumps(legacy))
    prepare_output(DatasetConfig(), tmp_path)  # a directory of the same config is resumed, not refused
    with pytest.raises(ConfigError) as info:
        DatasetConfig(dt=0.0)  # the old spelling of "unset" is not a time step
    assert info.value.field == "dt"
