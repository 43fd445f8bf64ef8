"""Command-line options generated from config dataclass fields: one `--field-name` per field, help from metadata.

`smoke-video simulate` (a `SceneConfig`) and `build-dataset` (a `DatasetConfig`, which extends it) both build their
options here, so a field, its type, its help and its checks exist once: in the dataclass. An option not given
is absent from the parsed namespace (the config's own default or preset value stays); a field whose metadata
names a `cli_unset` word (e.g. `--family random`) takes None for it.
"""

from __future__ import annotations

import argparse
import dataclasses

from smoke_video.cli.errors import CLIError
from smoke_video.sim.dataset_config import ConfigError


_TYPES = {"int": int, "float": float, "str": str}
PREFIX = "cfg_"  # namespace attributes of config fields: cfg_<field>


def flag(name: str) -> str:
    """A field name as its option: `sketch_k` -> `--sketch-k`."""
    return "--" + name.replace("_", "-")


def field_type(field: dataclasses.Field) -> type:
    """The option type of an annotation string (`from __future__ import annotations`): "int", "float | None", ..."""
    names = [part.strip() for part in str(field.type).split("|") if part.strip() != "None"]
    if len(names) != 1 or names[0] not in _TYPES:
        raise TypeError(f"{field.name}: expected an int, float or str field (optionally | None), got {field.type}")
    return _TYPES[names[0]]


def config_fields(cls: type, exclude: tuple[str, ...] = ()) -> list[dataclasses.Field]:
    return [f for f in dataclasses.fields(cls) if f.name not in exclude]


def add_config_flags(
    group: argparse._ActionsContainer,
    cls: type,
    defaults: object,
    exclude: tuple[str, ...] = (),
    label: str = "default",
) -> None:
    """One option per field of dataclass `cls`, its help from `metadata["help"]`, `defaults`' value shown as `label`."""
    for f in config_fields(cls, exclude):
        kind = field_type(f)
        unset = f.metadata.get("cli_unset")
        default = getattr(defaults, f.name)
        shown = unset if default is None and unset else "unset" if default is None else default
        text = f"{f.metadata.get('help', f.name)} ({label}: {shown})".replace("%", "%%")
        metavar = f"{kind.__name__.upper()}" + (f"|{unset}" if unset else "")
        group.add_argument(
            flag(f.name), type=kind, default=argparse.SUPPRESS, metavar=metavar, dest=PREFIX + f.name, help=text
        )


def config_overrides(args: argparse.Namespace, cls: type, exclude: tuple[str, ...] = ()) -> dict:
    """The fields given on the command line, as keyword arguments of `cls` (`cli_unset` words -> None)."""
    overrides = {}
    for f in config_fields(cls, exclude):
        if hasattr(args, PREFIX + f.name):
            value = getattr(args, PREFIX + f.name)
            overrides[f.name] = None if value == f.metadata.get("cli_unset") else value
    return overrides


def add_size_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--size", type=int, default=None, help="sets both --height and --width (each overrides it when given)"
    )


def with_size(overrides: dict, size: int | None) -> dict:
    """`--size` fills height and width unless given themselves."""
    if size is not None:
        overrides = {"height": size, "width": size, **overrides}
    return overrides


def config_error(err: ConfigError, size: int | None, given: dict) -> CLIError:
    """A ConfigError as the CLIError naming the option the bad value came from (`given`: `config_overrides`)."""
    from_size = err.field in ("height", "width") and size is not None and err.field not in given
    return CLIError(f"{'--size' if from_size else flag(err.field)}: {err.message}")
