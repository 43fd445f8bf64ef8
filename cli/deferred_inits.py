"""Package initialisers the CLI's process runs only when something asks for them.

A few packages of diffusers and transformers import every one of their modules in their `__init__`, although
`generate` uses two or three of each: `diffusers.models.autoencoders`, `.unets` and `.transformers` (a hundred
model files; `.transformers` pulls in `diffusers.hooks`, whose `__init__` imports peft), and `transformers.models`
(its `__init__` reads the source of every model folder to build its lazy index: 0.7 s on the 2-core VM). Importing
`diffusers.models.unets.unet_2d_condition` or `transformers.models.clip.modeling_clip` runs the package's
`__init__` first.

`defer_package_inits()` puts a stand-in module for each of those packages in `sys.modules` before anything imports
them. A stand-in is the package itself minus its `__init__`: the same name, spec and `__path__`, so its submodules
import from their own files as usual; the first time anything reads one of its other attributes (`from
diffusers.models.unets import UNet3DConditionModel`, `transformers.models.clip`), the package's own `__init__` runs
in it and the attribute is looked up as it would have been. Nothing changes but when the `__init__` runs.

Only the `smoke-video` console script (`cli/main.entry`) defers, in its own process; importing smoke_video as a
library changes nothing. A package already imported is left alone.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path


DEFERRED = (
    "diffusers.models.autoencoders",
    "diffusers.models.unets",
    "diffusers.models.transformers",
    "diffusers.hooks",
    "transformers.models",
)


def _package_spec(name: str) -> importlib.machinery.ModuleSpec | None:
    """The spec of package `name` (`a.b.c`), found from its top-level package's folder without importing `a.b`."""
    top, *rest = name.split(".")
    top_spec = importlib.util.find_spec(top)  # a top-level lookup imports nothing
    if top_spec is None or not top_spec.submodule_search_locations:
        return None
    for root in top_spec.submodule_search_locations:
        init = Path(root, *rest, "__init__.py")
        if init.is_file():
            return importlib.util.spec_from_file_location(name, init, submodule_search_locations=[str(init.parent)])
    return None


def _stand_in(spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
    module = importlib.util.module_from_spec(spec)
    name = spec.name

    def __getattr__(attr: str):  # noqa: N807 (PEP 562's module-level hook)
        if attr.startswith("__"):  # the import system's own probes (__path__, __spec__, ...) never run it
            raise AttributeError(f"module {name!r} has no attribute {attr!r}")
        del module.__dict__["__getattr__"]
        spec.loader.exec_module(module)  # the package's own __init__, in this module
        real = sys.modules.get(name, module)  # some packages put a lazy module of their own in sys.modules
        parent, _, child = name.rpartition(".")
        if real is not module:
            module.__getattr__ = lambda later: getattr(real, later)  # who holds this module still sees it all
            if parent in sys.modules:
                setattr(sys.modules[parent], child, real)
        return getattr(real, attr)

    module.__getattr__ = __getattr__
    return module


def defer_package_inits(names: tuple[str, ...] = DEFERRED) -> list[str]:
    """Install a stand-in for each package of `names` not imported yet; returns the names deferred."""
    deferred = []
    for name in names:
        if name in sys.modules or name.rpartition(".")[0] in sys.modules:
            continue  # imported already (or its parent is, which may have imported it its own way)
        spec = _package_spec(name)
        if spec is None:
            continue  # not installed: the import fails later as it would have
        sys.modules[name] = _stand_in(spec)
        deferred.append(name)
    return deferred
