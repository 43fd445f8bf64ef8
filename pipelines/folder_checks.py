"""Checks of a saved pipeline folder's contents: configs in range before loading, weights and tokenizers after.

`check_folder_configs(folder)` runs before diffusers builds anything (`CustomPipelineFolderMixin.from_pretrained`):
every field of every component's config (and of `model_index.json`, the pipeline's recorded sampling defaults) is
checked generically, by the type its class declares (the `__init__` default or annotation), for finiteness, and by
the rules of `_FIELD_RULES` (sizes, step counts, guidance scales, probabilities, ...); each scheduler is built from
its config and its noise schedule checked (betas in (0, 1)). `check_loaded_pipeline(folder, pipe)` runs after
loading, before any call: every model's weights file holds exactly the model's parameters (a missing or an extra key
is an error, not diffusers' "newly initialized" warning), every tokenizer has the vocabulary of its text encoder (a
deleted `tokenizer.json` loads as a 2-token vocabulary otherwise), and every U-Net's default size is within reach.

Every error is one `ValueError` naming the folder, the component and the field ("FOLDER: unet/config.json:
sample_size: expected ..., got ...").
"""

from __future__ import annotations

import importlib
import inspect
import json
import math
import os
import re
from collections.abc import Callable, Iterator
from typing import Any

import torch


MAX_DEFAULT_SIDE = 2048  # px: a U-Net whose configured sample size means a larger default image is refused
MAX_SAMPLE_SIZE = 4096  # any `sample_size` field (pixels or latents)
MAX_INT = 1 << 24  # any other integer field of a config (sizes, counts, vocabularies)
MAX_TRAIN_TIMESTEPS = 100_000
MAX_GUIDANCE_SCALE = 100.0  # as generate's --guidance-scale
WEIGHT_SUFFIX = ".safetensors"


class FolderError(ValueError):
    """A saved pipeline folder whose contents are out of range or incomplete; the message names folder and field."""


def _fail(folder: str, where: str, field: str, expected: str, got: Any) -> None:
    raise FolderError(f"{folder}: {where}: {field}: expected {expected}, got {got!r}")


# ---- generic field rules ----------------------------------------------------------------------------------------


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _positive_int(value: Any) -> str | None:
    return None if _is_int(value) and 1 <= value <= MAX_INT else f"an integer in [1, {MAX_INT}]"


def _probability(value: Any) -> str | None:
    return None if _is_number(value) and 0.0 <= value <= 1.0 else "a number in [0, 1]"


def _open_probability(value: Any) -> str | None:
    return None if _is_number(value) and 0.0 < value < 1.0 else "a number in (0, 1)"


def _positive(value: Any) -> str | None:
    return None if _is_number(value) and math.isfinite(value) and value > 0 else "a finite number > 0"


def _sample_size(value: Any) -> str | None:
    sides = value if isinstance(value, (list, tuple)) else [value]
    ok = len(sides) in (1, 2) and all(_is_int(s) and 1 <= s <= MAX_SAMPLE_SIZE for s in sides)
    return None if ok else f"an integer (or a pair) in [1, {MAX_SAMPLE_SIZE}]"


def _guidance(value: Any) -> str | None:
    ok = _is_number(value) and math.isfinite(value) and 0.0 <= value <= MAX_GUIDANCE_SCALE
    return None if ok else f"a number in [0, {MAX_GUIDANCE_SCALE:g}]"


def _steps(value: Any) -> str | None:
    return None if value is None or (_is_int(value) and value >= 1) else "None or an integer >= 1"


def _correlation(value: Any) -> str | None:
    return None if value is None or (_is_number(value) and 0.0 <= value < 1.0) else "None or a number in [0, 1)"


def _train_timesteps(value: Any) -> str | None:
    ok = _is_int(value) and 1 <= value <= MAX_TRAIN_TIMESTEPS
    return None if ok else f"an integer in [1, {MAX_TRAIN_TIMESTEPS}]"


# (pattern on the field name, rule). The first match applies, to the value or to each element of a list value.
_FIELD_RULES: tuple[tuple[re.Pattern, Callable[[Any], str | None]], ...] = tuple(
    (re.compile(pattern), rule)
    for pattern, rule in (
        (r"^sample_size$", _sample_size),
        (r"^beta_(start|end)$", _open_probability),
        (r"^num_train_timesteps$", _train_timesteps),
        (r"guidance_scale$", _guidance),
        (r"num_inference_steps$", _steps),
        (r"correlation$", _correlation),
        (r"(^|_)(eps|epsilon)$", _positive),
        (r"dropout", _probability),
        (r"^(scaling_factor|psi_scale)$", _positive),
        (
            r"(channels|_dim|_size|heads|groups|length|layers|per_block|factor|positions|embeddings)$",
            lambda v: _positive_int(v) if _is_int(v) else None,  # a float of such a name: its annotation's rule
        ),
    )
)


def _numbers(value: Any) -> Iterator[Any]:
    if isinstance(value, (list, tuple)):
        for item in value:
            yield from _numbers(item)
    elif isinstance(value, dict):
        for item in value.values():
            yield from _numbers(item)
    elif _is_number(value):
        yield value


_SIMPLE_TYPES = {"int": int, "float": float, "bool": bool, "str": str, "None": type(None)}


def _declared_types(param: inspect.Parameter) -> tuple[type, ...] | None:
    """The plain types a keyword may take, from its annotation ("int | None") or else its default; None: unknown."""
    annotation = param.annotation
    if isinstance(annotation, str) or annotation is not inspect.Parameter.empty:
        text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))
        text = re.sub(r"^(typing\.)?Optional\[(.*)\]$", r"\2 | None", text.strip())
        names = [part.strip() for part in text.split("|")]
        if names and all(name in _SIMPLE_TYPES for name in names):
            types = {_SIMPLE_TYPES[name] for name in names}
            if param.default is None:
                types.add(type(None))
            return tuple(types)
    default = param.default
    if default is inspect.Parameter.empty or default is None:
        return None
    if isinstance(default, bool):
        return (bool,)
    if isinstance(default, (int, float, str)):
        return (type(default),)
    return None


def _type_ok(value: Any, types: tuple[type, ...]) -> bool:
    if isinstance(value, bool):
        return bool in types
    if isinstance(value, int):
        return int in types or float in types
    return isinstance(value, types)


def _type_words(types: tuple[type, ...]) -> str:
    words = {int: "an integer", float: "a number", bool: "true or false", str: "a string", type(None): "null"}
    return " or ".join(words[t] for t in types)


def check_fields(config: dict, signature_of: Any, folder: str, where: str) -> None:
    """Check every field of `config` (a component's config.json, or model_index.json) against its class' signature
    (`signature_of`, a callable or None) and the name rules; raise FolderError naming `where` and the field."""
    params: dict[str, inspect.Parameter] = {}
    if signature_of is not None:
        try:
            params = dict(inspect.signature(signature_of).parameters)
        except (TypeError, ValueError):
            params = {}
    for field, value in config.items():
        if field.startswith("_") or field == "preset_config" or isinstance(value, dict):
            continue
        for number in _numbers(value):
            if isinstance(number, float) and not math.isfinite(number):
                _fail(folder, where, field, "finite numbers", value)
            if _is_int(number) and abs(number) > MAX_INT and field != "num_train_timesteps":
                _fail(folder, where, field, f"integers of at most {MAX_INT}", value)
        param = params.get(field)
        types = _declared_types(param) if param is not None else None
        if types is not None and not _type_ok(value, types):
            _fail(folder, where, field, _type_words(types), value)
        for pattern, rule in _FIELD_RULES:
            if pattern.search(field):
                values = value if isinstance(value, (list, tuple)) and field != "sample_size" else [value]
                for item in values:
                    if item is None:  # "not set": the declared type says whether None is allowed
                        continue
                    expected = rule(item)
                    if expected is not None:
                        _fail(folder, where, field, expected, value)
                break


# ---- the folder, before loading ---------------------------------------------------------------------------------


def _component_class(spec: Any) -> type | None:
    """The class a model_index.json entry [library, class] names, if it is importable; None otherwise."""
    if not (isinstance(spec, (list, tuple)) and len(spec) == 2 and all(isinstance(s, str) for s in spec)):
        return None
    library, name = spec
    if not re.fullmatch(r"[A-Za-z_][\w.]*", library) or not (
        library in ("diffusers", "transformers") or library.startswith("smoke_video.")
    ):
        return None  # never import a module a folder names, except the libraries and our own package
    try:
        return getattr(importlib.import_module(library), name, None)
    except ImportError:
        return None


def _read_json(path: str, folder: str, where: str) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            loaded = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise FolderError(f"{folder}: {where}: expected a JSON object, got unreadable content ({err})") from None
    if not isinstance(loaded, dict):
        raise FolderError(f"{folder}: {where}: expected a JSON object, got {type(loaded).__name__}")
    return loaded


def _check_scheduler(cls: type, config: dict, folder: str, where: str) -> int:
    """Build the scheduler from its config; its betas must lie in (0, 1). Returns its num_train_timesteps."""

    try:
        scheduler = cls.from_config(config)
    except Exception as err:  # an unknown beta_schedule, a bad prediction_type, ...
        reason = " ".join(str(err).split())
        named = [k for k, v in config.items() if isinstance(v, str) and not k.startswith("_") and v in reason]
        field = f"{named[0]}: " if named else ""
        raise FolderError(f"{folder}: {where}: {field}expected a valid {cls.__name__} config, got {reason}") from None
    betas = getattr(scheduler, "betas", None)
    if isinstance(betas, torch.Tensor) and not bool(((betas > 0) & (betas < 1)).all()):
        field = "beta_end" if "beta_end" in config else "beta_schedule"
        _fail(folder, where, field, "a noise schedule with every beta in (0, 1)", config.get(field))
    return int(scheduler.config.get("num_train_timesteps", 1000))


def _check_tokenizer_files(cls: type, sub: str, folder: str, where: str) -> None:
    names = dict(getattr(cls, "vocab_files_names", {}) or {})
    files = set(os.listdir(sub))
    whole = names.pop("tokenizer_file", None)
    if whole in files or (names and all(name in files for name in names.values())):
        return
    wanted = " or ".join(filter(None, [whole, " + ".join(names.values())]))
    raise FolderError(f"{folder}: {where}: expected the tokenizer's vocabulary ({wanted}), got {sorted(files)}")


def check_folder_configs(folder: str | os.PathLike, pipeline_cls: type | None = None) -> None:
    """Every component config and the pipeline's own fields, before anything is built (see the module doc)."""
    folder = os.fspath(folder)
    index = _read_json(os.path.join(folder, "model_index.json"), folder, "model_index.json")
    steps_limit = None
    for name, spec in sorted(index.items()):
        if name.startswith("_") or not isinstance(spec, list) or len(spec) != 2 or spec[0] is None:
            continue
        cls = _component_class(spec)
        sub = os.path.join(folder, name)
        if cls is None or not os.path.isdir(sub):
            continue
        if "Tokenizer" in cls.__name__:
            _check_tokenizer_files(cls, sub, folder, name)
            continue
        config_name = "scheduler_config.json" if "Scheduler" in cls.__name__ else "config.json"
        path = os.path.join(sub, config_name)
        if not os.path.isfile(path):
            continue  # check_pipeline_folder names a missing config
        where = f"{name}/{config_name}"
        config = _read_json(path, folder, where)
        signature_of = getattr(cls, "config_class", None) or cls
        check_fields(config, signature_of.__init__, folder, where)
        if "Scheduler" in cls.__name__:
            limit = _check_scheduler(cls, config, folder, where)
            steps_limit = limit if steps_limit is None else min(steps_limit, limit)
    check_fields(index, getattr(pipeline_cls, "__init__", None), folder, "model_index.json")
    for field, value in sorted(index.items()):  # the recorded step counts: at most the schedulers' timesteps
        if field.endswith("num_inference_steps") and _is_int(value) and steps_limit and value > steps_limit:
            _fail(folder, "model_index.json", field, f"None or an integer in [1, {steps_limit}] (the schedulers' "
                  "training timesteps)", value)  # fmt: skip


# ---- the loaded pipeline, before any call ------------------------------------------------------------------------


def _file_keys(sub: str) -> set[str] | None:
    """The tensor names of a component's safetensors files (headers only); None without such files."""
    files = [f for f in os.listdir(sub) if f.endswith(WEIGHT_SUFFIX)]
    if not files:
        return None
    keys: set[str] = set()
    for name in files:
        with open(os.path.join(sub, name), "rb") as f:
            length = int.from_bytes(f.read(8), "little")
            header = json.loads(f.read(length))
        keys.update(k for k in header if k != "__metadata__")
    return keys


def _listed(keys: set[str], limit: int = 6) -> str:
    ordered = sorted(keys)
    return ", ".join(ordered[:limit]) + (f" and {len(ordered) - limit} more" if len(ordered) > limit else "")


def check_weights(folder: str, name: str, module: Any) -> None:
    """The component's weights file holds exactly its parameters and buffers (state_dict keys)."""
    sub = os.path.join(folder, name)
    if not os.path.isdir(sub):
        return
    stored = _file_keys(sub)
    if stored is None:
        return  # .bin weights: loaded by diffusers' own rules
    expected = set(module.state_dict())
    missing, unexpected = expected - stored, stored - expected
    tied = getattr(module, "_tied_weights_keys", None) or []
    if tied:  # transformers may leave a tied copy out of the file
        missing = {k for k in missing if not any(re.search(p, k) for p in (tied if isinstance(tied, list) else []))}
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} ({_listed(missing)})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} ({_listed(unexpected)})")
        raise FolderError(
            f"{folder}: {name}: expected weights for every parameter of {type(module).__name__}, got "
            + " and ".join(parts)
        )


def check_tokenizer(folder: str, name: str, tokenizer: Any, text_encoder: Any) -> None:
    """A tokenizer's vocabulary fits its text encoder's embedding table and is not a fallback of a few tokens."""
    vocab = getattr(getattr(text_encoder, "config", None), "vocab_size", None)
    if not _is_int(vocab):
        return
    size = len(tokenizer)
    if size > vocab or size < vocab // 2:
        raise FolderError(
            f"{folder}: {name}: expected a vocabulary of about the text encoder's {vocab} tokens, got {size} "
            "(a missing or damaged tokenizer.json / vocab.json?)"
        )


def check_default_sizes(folder: str, pipe: Any) -> None:
    """Each U-Net's configured sample size, times its VAE's factor, is at most MAX_DEFAULT_SIDE pixels."""
    for name, module in pipe.components.items():
        if not name.endswith("unet") or module is None:
            continue
        size = getattr(module.config, "sample_size", None)
        vae = pipe.components.get(name[: -len("unet")] + "vae")
        if size is None or vae is None:
            continue
        factor = 2 ** (len(vae.config.block_out_channels) - 1)
        sides = size if isinstance(size, (list, tuple)) else [size]
        if any(side * factor > MAX_DEFAULT_SIDE for side in sides):
            _fail(folder, f"{name}/config.json", "sample_size",
                  f"at most {MAX_DEFAULT_SIDE // factor} (a default size of at most {MAX_DEFAULT_SIDE} px with "
                  f"the VAE's factor {factor})", size)  # fmt: skip


def check_loaded_pipeline(folder: str | os.PathLike, pipe: Any) -> None:
    """Weights complete, tokenizers whole, default sizes within reach (see the module doc)."""

    folder = os.fspath(folder)
    components = pipe.components
    for name, module in components.items():
        if isinstance(module, torch.nn.Module):
            check_weights(folder, name, module)
        elif name.endswith("tokenizer") and module is not None and hasattr(module, "__len__"):
            encoder = components.get(name[: -len("tokenizer")] + "text_encoder")
            if encoder is not None:
                check_tokenizer(folder, name, module, encoder)
    check_default_sizes(folder, pipe)
