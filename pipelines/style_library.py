"""A model folder's styles: its img2img base (`style_base/`) and style LoRAs (`styles/NAME/`), as `LoRAStyleStep`s.

The shipped model carries the recipe's text-conditioned image U-Net with the first-frame autoencoder and the text
encoder as a diffusers-native `StableDiffusionImg2ImgPipeline` folder, `style_base/` (no safety checker, no feature
extractor), and beside it one folder per style LoRA, `styles/NAME/`: `pytorch_lora_weights.safetensors`
(`train_style_lora.py`'s final/, diffusers' `save_lora_weights` format) and `style.json` (its trigger word, the prompt
its images were captioned with and the img2img settings it was validated with). Anyone can load them without this
package:

    base = StableDiffusionImg2ImgPipeline.from_pretrained("smoke-cpu/style_base")
    base.load_lora_weights("smoke-cpu/styles/inkwash", weight_name="pytorch_lora_weights.safetensors")

`StyleLibraryMixin` gives `SmokeVideoPipeline` `available_styles()` and `load_style(name or folder, strength,
lora_scale)`, the `style=` of its call; the base and each LoRA load once per pipeline. A LoRA is checked against the
base before loading: diffusers skips keys that name no module of the U-Net with a warning, so a LoRA of another
architecture would otherwise load as "no LoRA" and the style would silently do nothing.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from diffusers.utils import logging as diffusers_logging

from smoke_video.pipelines.style import LoRAStyleStep
from smoke_video.pipelines.style_matte import check_smoke_matte


class _NoImageProcessorNotice(logging.Filter):
    """Drops transformers' notice that an image processor falls back to its PIL backend without torchvision."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "requires torchvision (not installed); falling back to" not in record.getMessage()


# diffusers' img2img module imports transformers' CLIP and SigLIP image processors, whose import tells the user to
# install torchvision; the style base has no feature extractor and uses neither, so that one notice is dropped.
_IMPORT_NOTICES = logging.getLogger("transformers.utils.import_utils")
_QUIET = _NoImageProcessorNotice()
_IMPORT_NOTICES.addFilter(_QUIET)
try:
    from diffusers import StableDiffusionImg2ImgPipeline  # noqa: E402 (under the filter above)
finally:
    _IMPORT_NOTICES.removeFilter(_QUIET)


STYLE_BASE = "style_base"  # the img2img base's folder inside a model folder
STYLES = "styles"  # the style LoRAs' folder inside a model folder
LORA_FILE = "pytorch_lora_weights.safetensors"
STYLE_FILE = "style.json"
MAX_LORA_SCALE = 10.0
_LORA_KEY = re.compile(r"^(unet|text_encoder)\.(.+)\.(lora\.down|lora\.up|lora_A|lora_B)(\.[^.]+)?\.weight$")


def available_styles(model_folder: str | os.PathLike | None) -> list[str]:
    """The names of the style LoRAs a model folder ships (its `styles/NAME/` with a LoRA file)."""
    root = Path(model_folder) / STYLES if model_folder else None
    if root is None or not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / LORA_FILE).is_file())


def resolve_style(model_folder: str | os.PathLike | None, style: str | os.PathLike) -> Path:
    """A style's LoRA folder: a name the model ships, or a folder (or its .safetensors file) of a LoRA."""
    spec = os.fspath(style)
    names = available_styles(model_folder)
    if spec in names:
        return Path(model_folder) / STYLES / spec
    path = Path(spec)
    if path.is_file() and path.suffix == ".safetensors":
        path = path.parent
    if path.is_dir() and (path / LORA_FILE).is_file():
        return path
    raise ValueError(
        f"style: expected one of the model's styles {names} or a folder holding {LORA_FILE}, got {spec!r}"
    )


def read_style_record(folder: str | os.PathLike) -> dict[str, Any]:
    """`style.json` of a LoRA folder ({} without one: a LoRA from elsewhere; the video prompt is then used)."""
    path = Path(folder) / STYLE_FILE
    if not path.is_file():
        return {}
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: expected the style's JSON record, got unreadable content ({err})") from None
    if not isinstance(record, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(record).__name__}")
    return record


def load_style_base(model_folder: str | os.PathLike | None) -> StableDiffusionImg2ImgPipeline:
    """The img2img base of a model folder (`style_base/`), progress bar off."""
    folder = Path(model_folder) / STYLE_BASE if model_folder else None
    if folder is None or not (folder / "model_index.json").is_file():
        raise ValueError(
            f"style: expected a model folder with an img2img base ({STYLE_BASE}/, as the shipped model has), got "
            f"{os.fspath(model_folder) if model_folder else 'a pipeline not loaded from a folder'}"
        )
    base = StableDiffusionImg2ImgPipeline.from_pretrained(
        folder, safety_checker=None, requires_safety_checker=False, local_files_only=True
    )
    base.set_progress_bar_config(disable=True)
    return base


def check_lora_fits(base: StableDiffusionImg2ImgPipeline, folder: str | os.PathLike) -> None:
    """Raise a ValueError unless every LoRA tensor of `folder` fits a module of the base (name and shape)."""
    state, _ = StableDiffusionImg2ImgPipeline.lora_state_dict(os.fspath(folder), weight_name=LORA_FILE)
    what = f"LoRA weights for this model's {type(base.unet).__name__}"
    if not state:
        raise ValueError(f"style {os.fspath(folder)!r}: expected {what}, got an empty LoRA file")
    models = {"unet": base.unet, "text_encoder": base.text_encoder}
    for key, tensor in state.items():
        match = _LORA_KEY.match(key)
        if match is None:
            raise ValueError(f"style {os.fspath(folder)!r}: expected {what}, got a tensor named {key!r}")
        model, path, kind = models[match.group(1)], match.group(2), match.group(3)
        try:
            layer = model.get_submodule(path)
        except AttributeError:
            raise ValueError(
                f"style {os.fspath(folder)!r}: expected {what} (another architecture?), got one for a layer "
                f"{match.group(1)}.{path} that this model does not have"
            ) from None
        layer = getattr(layer, "base_layer", layer)  # a layer that holds a LoRA already
        down = kind in ("lora.down", "lora_A")
        if isinstance(layer, torch.nn.Linear):
            size, ndim = layer.in_features if down else layer.out_features, 2
        elif isinstance(layer, torch.nn.Conv2d):
            size, ndim = layer.in_channels if down else layer.out_channels, 4
        else:
            size, ndim = -1, -1
        if tensor.ndim != ndim or tensor.shape[1 if down else 0] != size:
            raise ValueError(
                f"style {os.fspath(folder)!r}: expected {what} (another architecture?), got {key} of shape "
                f"{tuple(tensor.shape)} for a layer of {size} features"
            )


def check_lora_loaded(base: StableDiffusionImg2ImgPipeline, folder: str | os.PathLike, adapter: str) -> None:
    """Raise a ValueError unless diffusers gave every layer the file names its LoRA (it skips what it cannot map)."""
    state, _ = StableDiffusionImg2ImgPipeline.lora_state_dict(os.fspath(folder), weight_name=LORA_FILE)
    wanted = {m.group(1) + "." + m.group(2) for m in map(_LORA_KEY.match, state) if m}
    models = {"unet": base.unet, "text_encoder": base.text_encoder}
    loaded = {
        f"{prefix}.{name}"
        for prefix, model in models.items()
        for name, module in model.named_modules()
        if adapter in getattr(module, "lora_A", {})
    }
    if wanted - loaded:
        missing = sorted(wanted - loaded)
        raise ValueError(
            f"style {os.fspath(folder)!r}: expected all {len(wanted)} LoRA layers to load, got {len(missing)} that "
            f"diffusers did not apply (e.g. {missing[0]}: a file mixing peft and diffusers key names?)"
        )


@contextlib.contextmanager
def _quiet_lora_loading() -> Iterator[None]:
    """diffusers' "no LoRA keys for the text encoder" and peft's "multiple adapters" notices off while a checked LoRA
    loads: `check_lora_fits` before and `check_lora_loaded` after say what matters, as errors."""
    verbosity = diffusers_logging.get_verbosity()
    diffusers_logging.set_verbosity_error()
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Already found a `peft_config` attribute", category=UserWarning)
            yield
    finally:
        diffusers_logging.set_verbosity(verbosity)


class StyleLibraryMixin:
    """`available_styles()` and `load_style()` for a pipeline loaded from a model folder (its `name_or_path`)."""

    def available_styles(self) -> list[str]:
        """The style names this pipeline's folder ships (`styles/NAME/`)."""
        return available_styles(self._style_folder())

    def _style_folder(self) -> str | None:
        folder = getattr(self.config, "_name_or_path", None)
        return folder if folder and os.path.isdir(folder) else None

    def load_style(
        self,
        style: str | os.PathLike,
        strength: float | None = None,
        lora_scale: float | None = None,
        **kwargs: Any,
    ) -> LoRAStyleStep:
        """A `LoRAStyleStep` of a shipped style (by name) or a LoRA folder on this model's img2img base.

        strength: how much of the first frame img2img re-noises, in (0, 1]; lora_scale: the LoRA's weight (0 =
        img2img without it); both default to the style's `style.json` (else 0.6 and 1). `kwargs` go to
        `LoRAStyleStep` (num_inference_steps, guidance_scale, prompt, timestep_spacing, smoke_matte, ...), over the
        style's recorded settings.
        """
        folder = resolve_style(self._style_folder(), style)
        record = read_style_record(folder)
        strength = record.get("strength", 0.6) if strength is None else strength
        lora_scale = record.get("lora_scale", 1.0) if lora_scale is None else lora_scale
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not 0.0 < strength <= 1.0:
            raise ValueError(f"style strength: expected a number in (0, 1], got {strength!r}")
        if (
            isinstance(lora_scale, bool)
            or not isinstance(lora_scale, (int, float))
            or not (math.isfinite(lora_scale) and 0.0 <= lora_scale <= MAX_LORA_SCALE)
        ):
            raise ValueError(f"style scale: expected a number in [0, {MAX_LORA_SCALE:g}], got {lora_scale!r}")
        cache = self.__dict__.setdefault("_style_cache", {})
        if "base" not in cache:
            cache["base"] = load_style_base(self._style_folder())
        base = cache["base"]
        adapter = cache.setdefault("adapters", {}).get(os.path.realpath(folder))
        if adapter is None:
            check_lora_fits(base, folder)
            adapter = f"style_{len(cache['adapters'])}"
            with _quiet_lora_loading():
                base.load_lora_weights(os.fspath(folder), weight_name=LORA_FILE, adapter_name=adapter)
            try:
                check_lora_loaded(base, folder, adapter)
            except ValueError:
                base.delete_adapters(adapter)
                raise
            cache["adapters"][os.path.realpath(folder)] = adapter
        recorded = ("prompt", "num_inference_steps", "guidance_scale", "timestep_spacing", "smoke_matte")
        settings = {key: record[key] for key in recorded if key in record}
        if "smoke_matte" in record:  # the folder's own value, named as such
            check_smoke_matte(record["smoke_matte"], f"{Path(folder) / STYLE_FILE}: smoke_matte")
        return LoRAStyleStep(
            base, strength=float(strength), lora_scale=float(lora_scale), adapter_name=adapter,
            **{**settings, **kwargs},
        )  # fmt: skip
