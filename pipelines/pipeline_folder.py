"""Saved pipeline folders that `diffusers.DiffusionPipeline.from_pretrained` can load.

diffusers resolves `model_index.json`'s `_class_name` inside the `diffusers` package, so a class
of ours is only found through diffusers' custom-pipeline mechanism: `_class_name` is a pair
[module file, class] and the folder holds that module file. Ours is a two-line shim that imports
the class from the installed `smoke_video` package (the folder carries no model code). diffusers
runs such a file only with `trust_remote_code=True`:

    DiffusionPipeline.from_pretrained(path, trust_remote_code=True)

Our own `from_pretrained` (on the class) needs no flag: `load_config` reads the pair back as the
plain class name, so diffusers takes the class it was called on. Only pass the flag for folders you saved
yourself: with it diffusers runs whatever `.py` file the folder names.

Provenance: `save_pretrained` also writes the pipeline's `provenance` record (`smoke_video.provenance`:
random preset, training run or user folder) and `from_pretrained` reads it back; a local folder without
one loads as "user-folder".
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator

from diffusers.utils import logging as diffusers_logging
from transformers.utils import logging as transformers_logging

from smoke_video import provenance as prov
from smoke_video.atomic import atomic_write_text
from smoke_video.pipelines import folder_checks


_SHIM = '''"""Written by smoke_video's save_pretrained so that DiffusionPipeline.from_pretrained finds {cls}."""

from {module} import {cls}  # noqa: F401
'''


@contextlib.contextmanager
def _quiet_loading(quiet: bool) -> Iterator[None]:
    """diffusers' and transformers' load-time warnings silenced (the folder checks report what matters)."""
    if not quiet:
        yield
        return

    levels = diffusers_logging.get_verbosity(), transformers_logging.get_verbosity()
    diffusers_logging.set_verbosity_error()
    transformers_logging.set_verbosity_error()
    try:
        yield
    finally:
        diffusers_logging.set_verbosity(levels[0])
        transformers_logging.set_verbosity(levels[1])


class CustomPipelineFolderMixin:
    """Mixin for a `DiffusionPipeline` subclass: `save_pretrained` adds the shim; `load_config` undoes the pair.

    `diffusers.DiffusionPipeline.from_pretrained(folder)` then needs `trust_remote_code=True` (diffusers 0.43 has no
    other route to a class outside its package); without it diffusers raises a `ValueError` naming the shim file.
    `provenance` says where the weights came from (None: not known, e.g. built from modules directly).
    """

    provenance: prov.Provenance | None = None

    def save_pretrained(
        self, save_directory: str | os.PathLike, *args, is_main_process: bool = True, **kwargs
    ) -> None:
        super().save_pretrained(save_directory, *args, is_main_process=is_main_process, **kwargs)
        if not is_main_process:
            return
        module = type(self).__module__
        shim_name = module.rsplit(".", 1)[-1]
        index_path = os.path.join(save_directory, "model_index.json")
        with open(index_path, encoding="utf-8") as f:
            index = json.load(f)
        index["_class_name"] = [shim_name, type(self).__name__]
        atomic_write_text(index_path, json.dumps(index, indent=2, sort_keys=True) + "\n")
        shim = _SHIM.format(module=module, cls=type(self).__name__)
        atomic_write_text(os.path.join(save_directory, f"{shim_name}.py"), shim)
        if self.provenance is not None:
            prov.write(save_directory, self.provenance)

    @classmethod
    def from_pretrained(cls, pretrained_model_name_or_path: str | os.PathLike, **kwargs):
        """diffusers' `from_pretrained`, plus the folder's provenance record ("user-folder" if it has none).

        A local folder is checked first (`check_pipeline_folder`); any other failure to load it is one
        `ValueError` naming the folder, not a library traceback.
        """
        local = os.path.isdir(pretrained_model_name_or_path)
        if local:
            check_pipeline_folder(pretrained_model_name_or_path)
            folder_checks.check_folder_configs(pretrained_model_name_or_path, cls)
        try:
            with _quiet_loading(local):  # a missing weight is our error below, not a "newly initialized" warning
                pipe = super().from_pretrained(pretrained_model_name_or_path, **kwargs)
        except Exception as err:
            if not local:
                raise
            reason = " ".join(str(err).split())[:400] or type(err).__name__
            raise ValueError(
                f"{os.fspath(pretrained_model_name_or_path)}: expected a pipeline folder written by save_pretrained, "
                f"got one that does not load ({type(err).__name__}: {reason})"
            ) from err
        if local:
            folder_checks.check_loaded_pipeline(pretrained_model_name_or_path, pipe)
            pipe.provenance = prov.of_folder(pretrained_model_name_or_path)
        return pipe

    @classmethod
    def load_config(cls, *args, **kwargs) -> dict | tuple:
        loaded = super().load_config(*args, **kwargs)
        config = loaded[0] if isinstance(loaded, tuple) else loaded
        class_name = config.get("_class_name")
        if isinstance(class_name, (list, tuple)) and len(class_name) == 2:
            config["_class_name"] = class_name[1]
        return loaded


WEIGHT_SUFFIXES = (".safetensors", ".bin", ".safetensors.index.json", ".bin.index.json")
CONFIG_FILES = ("config.json", "scheduler_config.json", "tokenizer_config.json")


def _check_safetensors(path: str) -> None:
    """A cheap header check: 8-byte little-endian length, then that many bytes of JSON (what safetensors reads first)."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(8)
        length = int.from_bytes(head, "little") if len(head) == 8 else -1
        if not 2 <= length <= size - 8:
            raise ValueError(f"{path}: expected a safetensors file, got {size} bytes without a valid header")
        try:
            header = json.loads(f.read(length))
        except (UnicodeDecodeError, json.JSONDecodeError):
            header = None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: expected a safetensors file, got a corrupt header")


def check_pipeline_folder(folder: str | os.PathLike) -> None:
    """Check a saved pipeline folder before loading: model_index.json, each component's folder, config and weights.

    Raises one `ValueError` naming the first missing or corrupt file (diffusers' own messages name `.bin` files
    when a `.safetensors` is missing, and a corrupt file surfaces as a Rust deserialiser error).
    """
    folder = os.fspath(folder)
    index_path = os.path.join(folder, "model_index.json")
    try:
        with open(index_path, encoding="utf-8") as f:
            index = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"{folder}: expected a folder written by save_pretrained, got no model_index.json") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{index_path}: expected the pipeline's JSON index, got unreadable content ({err})") from None
    if not isinstance(index, dict):
        raise ValueError(f"{index_path}: expected a JSON object, got {type(index).__name__}")
    for name, spec in sorted(index.items()):
        if name.startswith("_") or not (isinstance(spec, list) and len(spec) == 2) or spec[0] is None:
            continue
        sub = os.path.join(folder, name)
        if not os.path.isdir(sub):
            raise ValueError(f"{sub}: expected the {name} component's folder ({spec[1]}), got none")
        files = os.listdir(sub)
        is_tokenizer = "Tokenizer" in str(spec[1])  # by class, so every tokenizer component (frame_tokenizer too)
        if not any(f in files for f in CONFIG_FILES) and not is_tokenizer:
            raise ValueError(f"{sub}: expected the {name} component's config ({' or '.join(CONFIG_FILES)}), got none")
        if "Scheduler" in str(spec[1]) or is_tokenizer:  # configuration only, no weights
            continue
        weights = sorted(f for f in files if f.endswith(WEIGHT_SUFFIXES))
        if not weights:
            raise ValueError(
                f"{sub}: expected the {name} component's weights (*.safetensors, as save_pretrained writes), got none"
            )
        for f in weights:
            if f.endswith(".safetensors"):
                _check_safetensors(os.path.join(sub, f))
