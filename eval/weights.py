"""Locating backbone weights and reading them safely; clear errors for missing files or wrong keys.

Search order for each backbone: the explicit path (CLI flag), the environment variable, then
known install locations (the torch hub cache, the `lpips` package's data files). State dicts are
read with `torch.load(weights_only=True)` or from safetensors: never arbitrary pickle execution.
A TorchScript I3D is code; `smoke_video.eval.i3d` runs one only on an explicit opt-in naming the file.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file


I3D_ENV = "SMOKE_VIDEO_I3D_WEIGHTS"
LPIPS_ENV = "SMOKE_VIDEO_LPIPS_WEIGHTS"
ALEXNET_ENV = "SMOKE_VIDEO_ALEXNET_WEIGHTS"
ALEXNET_HUB_FILE = "alexnet-owt-7be5be79.pth"  # torchvision's ImageNet AlexNet
LPIPS_PACKAGE_FILE = ("weights", "v0.1", "alex.pth")  # inside the installed `lpips` package
# Kinetics-400 I3D files used by the FVD literature: pytorch-i3d state dicts first; StyleGAN-V's TorchScript
# port last (found, but only run with the explicit --i3d-torchscript opt-in).
I3D_HUB_FILES = ("i3d_pretrained_400.pt", "rgb_imagenet.pt", "i3d_torchscript.pt")


class MissingWeightsError(FileNotFoundError):
    """A backbone's weights were not found; the message lists every place looked and how to provide them."""


class CheckpointKeyError(ValueError):
    """A checkpoint's keys do not match the network's standard key layout."""


@dataclass(frozen=True)
class WeightsSource:
    backbone: str  # e.g. "I3D (Kinetics-400)"
    path: Path | None  # resolved file, None for a random-init backbone
    origin: str  # how it was found: "flag", "env SMOKE_VIDEO_...", "torch hub cache", "lpips package", "random-init"

    @property
    def is_random(self) -> bool:
        return self.path is None

    def describe(self) -> str:
        return (
            f"{self.backbone}: random-init (timing/testing only)"
            if self.is_random
            else f"{self.backbone}: {self.path} ({self.origin})"
        )


def torch_hub_checkpoints_dir() -> Path:
    """`$TORCH_HOME/hub/checkpoints` (torch's default: $XDG_CACHE_HOME/torch or ~/.cache/torch)."""
    torch_home = os.environ.get("TORCH_HOME") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "torch"
    )
    return Path(torch_home) / "hub" / "checkpoints"


def lpips_package_weights() -> Path | None:
    """The `lpips` package's `weights/v0.1/alex.pth`, found without importing lpips (it imports torchvision)."""
    try:
        spec = importlib.util.find_spec("lpips")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        path = Path(location).joinpath(*LPIPS_PACKAGE_FILE)
        if path.is_file():
            return path
    return None


@dataclass(frozen=True)
class WeightsSpec:
    backbone: str  # human-readable network name, e.g. "I3D (Kinetics-400)"
    flag: str  # CLI flag that names the file explicitly
    env: str  # environment variable that names the file
    hub_files: tuple[str, ...] = ()  # file names looked for in the torch hub cache, in order
    lpips_package: bool = False  # also look for the installed `lpips` package's weights/v0.1/alex.pth

    def random_init(self) -> WeightsSource:
        """The source recorded for a random-init stand-in of this backbone (tests and timing only)."""
        return WeightsSource(self.backbone, None, "random-init")


I3D_SPEC = WeightsSpec("I3D (Kinetics-400)", "--i3d-weights", I3D_ENV, hub_files=I3D_HUB_FILES)
ALEXNET_SPEC = WeightsSpec("AlexNet (ImageNet)", "--alexnet-weights", ALEXNET_ENV, hub_files=(ALEXNET_HUB_FILE,))
LPIPS_SPEC = WeightsSpec("LPIPS v0.1 linear layers (alex)", "--lpips-weights", LPIPS_ENV, lpips_package=True)


def resolve_weights(spec: WeightsSpec, explicit: str | os.PathLike | None = None) -> WeightsSource:
    """The file for `spec`: the explicit path (flag), then $env, then the hub cache / lpips package; else MissingWeightsError."""
    if explicit:
        path = Path(explicit).expanduser()
        if path.is_file():
            return WeightsSource(spec.backbone, path, "flag")
        raise MissingWeightsError(f"{spec.backbone} weights: {spec.flag} {path} is not a file")
    looked: list[str] = []
    value = os.environ.get(spec.env)
    if value:
        path = Path(value).expanduser()
        if path.is_file():
            return WeightsSource(spec.backbone, path, f"env {spec.env}")
        looked.append(f"${spec.env}={path} (not a file)")
    else:
        looked.append(f"${spec.env} (unset)")
    hub = torch_hub_checkpoints_dir()
    candidates: list[tuple[Path | None, str]] = [(hub / name, "torch hub cache") for name in spec.hub_files]
    hints = [f"place {' or '.join(spec.hub_files)} in {hub}"] if spec.hub_files else []
    if spec.lpips_package:
        candidates.append((lpips_package_weights(), "lpips package weights/v0.1/alex.pth"))
        hints.append("`pip install --no-deps lpips` (only its alex.pth is read; lpips itself is never imported)")
    for path, origin in candidates:
        if path is None:
            looked.append(origin + " (not installed)")
        elif path.is_file():
            return WeightsSource(spec.backbone, path, origin)
        else:
            looked.append(str(path))
    raise MissingWeightsError(
        f"{spec.backbone} weights not found; looked for: {', '.join(looked)}; provide them with {spec.flag} PATH, "
        f"${spec.env}, or {' or '.join(hints)}"
    )


def read_state_dict(path: str | os.PathLike) -> dict:
    """Tensors of a .safetensors file or a torch checkpoint read with weights_only=True (a 'state_dict' entry is unwrapped)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        return dict(load_file(str(path), device="cpu"))
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as err:  # the safe unpickler refuses anything but tensors and containers
        raise ValueError(
            f"{path}: expected a safetensors file or a weights-only torch state dict, got: {err}"
        ) from err
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected a dict of tensors (a state dict), got {type(obj).__name__}")
    return dict(obj)


def check_keys(
    name: str, path: str | os.PathLike, expected: dict, got: dict, optional_suffixes: tuple[str, ...] = ()
) -> None:
    """Raise CheckpointKeyError listing missing, unexpected and mis-shaped keys (suffixes in `optional_suffixes` may be absent)."""
    missing = sorted(k for k in expected if k not in got and not k.endswith(optional_suffixes))
    unexpected = sorted(k for k in got if k not in expected)
    shapes = sorted(
        f"{k}: expected {tuple(expected[k].shape)}, got {tuple(got[k].shape)}"
        for k in expected
        if k in got and tuple(expected[k].shape) != tuple(got[k].shape)
    )
    if missing or unexpected or shapes:

        def head(items: list[str]) -> str:
            return (
                ", ".join(items[:8]) + (f", ... ({len(items)} in all)" if len(items) > 8 else "") if items else "none"
            )

        raise CheckpointKeyError(
            f"{path}: not a {name} checkpoint in the standard key layout; missing keys: {head(missing)}; "
            f"unexpected keys: {head(unexpected)}; wrong shapes: {head(shapes)}"
        )
