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

import json
import os

from smoke_video import provenance as prov
from smoke_video.atomic import atomic_write_text


_SHIM = '''"""Written by smoke_video's save_pretrained so that DiffusionPipeline.from_pretrained finds {cls}."""

from {module} import {cls}  # noqa: F401
'''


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
        """diffusers' `from_pretrained`, plus the folder's provenance record ("user-folder" if it has none)."""
        pipe = super().from_pretrained(pretrained_model_name_or_path, **kwargs)
        if os.path.isdir(pretrained_model_name_or_path):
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
