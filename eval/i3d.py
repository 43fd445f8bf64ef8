"""Inception-v1 I3D (Carreira & Zisserman 2017) for FVD: network, weight loading, and the standard preprocessing.

Module and parameter names follow pytorch-i3d (`Conv3d_1a_7x7.conv3d.weight`, `Mixed_3b.b1b.bn.running_mean`,
`logits.conv3d.bias`, ...), the layout of the Kinetics-400 state dicts used in the FVD literature;
TorchScript detectors (e.g. StyleGAN-V's `i3d_torchscript.pt`, a port of the TF-hub model of the
FVD paper) are executable code, so they load (through `torch.jit.load`) only on an explicit opt-in
(`allow_torchscript=True`, the CLI's `--i3d-torchscript FILE`); state dicts need none and are preferred.
They are called with `rescale=False, resize=False, return_features=True` (their 400-d pre-softmax
logits, as StyleGAN-V does) when their forward takes those arguments. FVD preprocessing as in the reference code (Unterthiner et al. 2018,
`frechet_video_distance.preprocess`): the first 16 frames, each resized to 224x224 with plain
bilinear interpolation (no anti-aliasing, no crop: non-square frames are squashed), RGB in [-1, 1].
"""

from __future__ import annotations

import os
import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from smoke_video.checksum import sha256_file
from smoke_video.eval.weights import I3D_SPEC, WeightsSource, check_keys, read_state_dict


FVD_RESOLUTION = 224  # frames are resized to this square size
FVD_CLIP_LEN = 16  # frames per clip
BN_EPS = 1e-3  # TF-style batch norm epsilon of the original network
RESIZE_TAG = "bilinear-noaa"  # how frames are resized (plain bilinear, half-pixel centres, no anti-aliasing)

# Inception module branch widths (b0, b1a, b1b, b2a, b2b, b3b), Carreira & Zisserman 2017 / pytorch-i3d.
MIXED = {
    "Mixed_3b": (192, (64, 96, 128, 16, 32, 32)),
    "Mixed_3c": (256, (128, 128, 192, 32, 96, 64)),
    "Mixed_4b": (480, (192, 96, 208, 16, 48, 64)),
    "Mixed_4c": (512, (160, 112, 224, 24, 64, 64)),
    "Mixed_4d": (512, (128, 128, 256, 24, 64, 64)),
    "Mixed_4e": (512, (112, 144, 288, 32, 64, 64)),
    "Mixed_4f": (528, (256, 160, 320, 32, 128, 128)),
    "Mixed_5b": (832, (256, 160, 320, 32, 128, 128)),
    "Mixed_5c": (832, (384, 192, 384, 48, 128, 128)),
}


def same_padding(size: tuple[int, ...], kernel: tuple[int, ...], stride: tuple[int, ...]) -> tuple[int, ...]:
    """TF 'SAME' padding as F.pad arguments (last dim first) for a (T, H, W) input."""
    pads: list[int] = []
    for s, k, st in zip(reversed(size), reversed(kernel), reversed(stride)):
        total = max(k - st, 0) if s % st == 0 else max(k - s % st, 0)
        pads += [total // 2, total - total // 2]
    return tuple(pads)


class Unit3D(nn.Module):
    """Conv3d with TF 'SAME' padding, optional batch norm and ReLU."""

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel: tuple[int, int, int] = (1, 1, 1),
        stride: tuple[int, int, int] = (1, 1, 1),
        bn: bool = True,
        relu: bool = True,
        bias: bool = False,
    ) -> None:
        super().__init__()
        self.kernel, self.stride, self.relu = tuple(kernel), tuple(stride), relu
        self.conv3d = nn.Conv3d(cin, cout, kernel_size=self.kernel, stride=self.stride, padding=0, bias=bias)
        self.bn = nn.BatchNorm3d(cout, eps=BN_EPS, momentum=0.01) if bn else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv3d(F.pad(x, same_padding(tuple(x.shape[2:]), self.kernel, self.stride)))
        if self.bn is not None:
            x = self.bn(x)
        return F.relu(x) if self.relu else x


class MaxPool3dSame(nn.Module):
    """Max pooling with TF 'SAME' (zero) padding; inputs are post-ReLU so zeros never win wrongly."""

    def __init__(self, kernel: tuple[int, int, int], stride: tuple[int, int, int]) -> None:
        super().__init__()
        self.kernel, self.stride = tuple(kernel), tuple(stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.pad(x, same_padding(tuple(x.shape[2:]), self.kernel, self.stride))
        return F.max_pool3d(x, self.kernel, self.stride)


class InceptionModule(nn.Module):
    """Four-branch Inception block: 1x1 | 1x1-3x3 | 1x1-3x3 | maxpool-1x1, concatenated over channels."""

    def __init__(self, cin: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        w0, w1a, w1b, w2a, w2b, w3b = widths
        self.b0 = Unit3D(cin, w0)
        self.b1a, self.b1b = Unit3D(cin, w1a), Unit3D(w1a, w1b, kernel=(3, 3, 3))
        self.b2a, self.b2b = Unit3D(cin, w2a), Unit3D(w2a, w2b, kernel=(3, 3, 3))
        self.b3a, self.b3b = MaxPool3dSame((3, 3, 3), (1, 1, 1)), Unit3D(cin, w3b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.b0(x), self.b1b(self.b1a(x)), self.b2b(self.b2a(x)), self.b3b(self.b3a(x))], dim=1)


class InceptionI3d(nn.Module):
    """Kinetics-400 InceptionI3d; `forward` returns (B, num_classes) logits averaged over time, `pool` (B, 1024) features."""

    def __init__(self, num_classes: int = 400, in_channels: int = 3) -> None:
        super().__init__()
        self.Conv3d_1a_7x7 = Unit3D(in_channels, 64, kernel=(7, 7, 7), stride=(2, 2, 2))
        self.MaxPool3d_2a_3x3 = MaxPool3dSame((1, 3, 3), (1, 2, 2))
        self.Conv3d_2b_1x1 = Unit3D(64, 64)
        self.Conv3d_2c_3x3 = Unit3D(64, 192, kernel=(3, 3, 3))
        self.MaxPool3d_3a_3x3 = MaxPool3dSame((1, 3, 3), (1, 2, 2))
        self.Mixed_3b, self.Mixed_3c = InceptionModule(*MIXED["Mixed_3b"]), InceptionModule(*MIXED["Mixed_3c"])
        self.MaxPool3d_4a_3x3 = MaxPool3dSame((3, 3, 3), (2, 2, 2))
        for name in ("Mixed_4b", "Mixed_4c", "Mixed_4d", "Mixed_4e", "Mixed_4f"):
            setattr(self, name, InceptionModule(*MIXED[name]))
        self.MaxPool3d_5a_2x2 = MaxPool3dSame((2, 2, 2), (2, 2, 2))
        self.Mixed_5b, self.Mixed_5c = InceptionModule(*MIXED["Mixed_5b"]), InceptionModule(*MIXED["Mixed_5c"])
        self.logits = Unit3D(1024, num_classes, bn=False, relu=False, bias=True)

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, T, H, W) in [-1, 1] -> Mixed_5c features, then the [2, 7, 7] average pool (clamped to the map size)."""
        for name, module in self.named_children():
            if name == "logits":
                break
            x = module(x)
        kernel = tuple(min(k, s) for k, s in zip((2, 7, 7), x.shape[2:]))
        return F.avg_pool3d(x, kernel, stride=1)  # (B, 1024, t, h, w)

    def pool(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, T, H, W) -> (B, 1024) average-pooled Mixed_5c features."""
        return self.trunk(x).mean(dim=(2, 3, 4))  # (B, 1024)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.logits(self.trunk(x)).mean(dim=(2, 3, 4))  # (B, num_classes)

    def init_random(self, generator: torch.Generator) -> InceptionI3d:
        """He-normal convs, identity batch norms (random-init backbone for tests and timing only)."""
        with torch.no_grad():
            for m in self.modules():
                if isinstance(m, nn.Conv3d):
                    m.weight.copy_(
                        torch.randn(m.weight.shape, generator=generator) * (2.0 / m.weight[0].numel()) ** 0.5
                    )
                    if m.bias is not None:
                        m.bias.zero_()
        return self


class TorchScriptRefused(ValueError):
    """A TorchScript detector was found but not opted into (it is code, not just weights)."""


def is_torchscript(path: str | os.PathLike) -> bool:
    """True for a TorchScript archive (a zip with a `code/` folder), False for a plain torch.save file."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as zf:
        return any("/code/" in name or name.startswith("code/") for name in zf.namelist())


STYLEGAN_V_DETECTOR_KWARGS = {"rescale": False, "resize": False, "return_features": True}


def detector_kwargs(module: nn.Module) -> dict[str, bool]:
    """StyleGAN-V's call arguments if the TorchScript forward accepts all of them, else none (a plain `forward(x)`)."""
    schema = getattr(module.forward, "schema", None)
    names = {a.name for a in schema.arguments} if schema is not None else set()
    return dict(STYLEGAN_V_DETECTOR_KWARGS) if names >= set(STYLEGAN_V_DETECTOR_KWARGS) else {}


def load_i3d_state_dict(path: str | os.PathLike) -> InceptionI3d:
    """InceptionI3d from a pytorch-i3d-layout state dict (safetensors or weights-only torch file)."""
    state = read_state_dict(path)
    model = InceptionI3d(num_classes=state["logits.conv3d.bias"].shape[0] if "logits.conv3d.bias" in state else 400)
    check_keys(
        "InceptionI3d (pytorch-i3d layout)",
        path,
        model.state_dict(),
        state,
        optional_suffixes=(".num_batches_tracked",),
    )
    model.load_state_dict(state, strict=False)
    return model


class I3DFeatureExtractor:
    """FVD features of videos: I3D loaded once, standard preprocessing, `__call__` on (F, 3, H, W) videos in [0, 1]."""

    def __init__(
        self,
        model: nn.Module,
        source: WeightsSource,
        identity: str,
        torchscript: bool = False,
        feature: str = "logits",
        resolution: int = FVD_RESOLUTION,
        clip_len: int = FVD_CLIP_LEN,
        device: str = "cpu",
    ) -> None:
        if feature not in ("logits", "pool"):
            raise ValueError(f"I3DFeatureExtractor: expected feature 'logits' or 'pool', got {feature!r}")
        if torchscript and feature != "logits":
            raise ValueError(
                "I3DFeatureExtractor: a TorchScript detector only provides its own features; use feature='logits'"
            )
        self.model = model.to(device).eval()
        self.source, self.torchscript, self.feature = source, torchscript, feature
        self.detector_kwargs = detector_kwargs(model) if torchscript else {}
        self.resolution, self.clip_len, self.device = resolution, clip_len, device
        # the resize method is part of the cache key: features cached by an earlier (anti-aliased) resize are not reused
        self.identity = f"{identity}|{feature}|res{resolution}|clip{clip_len}|{RESIZE_TAG}"

    @classmethod
    def load(cls, source: WeightsSource, allow_torchscript: bool = False, **kwargs) -> I3DFeatureExtractor:
        """From a state dict (safetensors / weights-only torch), or a TorchScript file if `allow_torchscript`.

        A TorchScript file runs its own code when called, so without the opt-in it is a `TorchScriptRefused`
        error naming the file and the flag, never loaded.
        """
        path = Path(source.path)
        if is_torchscript(path) and not allow_torchscript:
            raise TorchScriptRefused(
                f"{path}: expected a state dict, got a TorchScript file (executable code, found via {source.origin}); "
                f"to run it anyway pass --i3d-torchscript {path} (API: allow_torchscript=True), "
                "or use a pytorch-i3d state dict (.pt/.pth/.safetensors) with --i3d-weights"
            )
        digest = sha256_file(path)[:16]
        if is_torchscript(path):
            with warnings.catch_warnings():  # torch.jit is deprecated, but published FVD detectors are TorchScript
                warnings.simplefilter("ignore", DeprecationWarning)
                module = torch.jit.load(str(path), map_location="cpu")
            return cls(
                module,
                source,
                f"i3d-torchscript:{digest}",
                torchscript=True,
                **kwargs,
            )
        return cls(load_i3d_state_dict(path), source, f"i3d-state-dict:{digest}", **kwargs)

    @classmethod
    def random(cls, seed: int = 0, **kwargs) -> I3DFeatureExtractor:
        """Full-size InceptionI3d with random weights: for tests and timing only, never a real FVD."""
        model = InceptionI3d().init_random(torch.Generator().manual_seed(seed))
        return cls(model, I3D_SPEC.random_init(), f"i3d-random-init:seed{seed}", **kwargs)

    @classmethod
    def from_source(
        cls, source: WeightsSource, seed: int = 0, allow_torchscript: bool = False, **kwargs
    ) -> I3DFeatureExtractor:
        """`load(source, allow_torchscript)`, or `random(seed)` when the source is the random-init stand-in."""
        if source.is_random:
            return cls.random(seed=seed, **kwargs)
        return cls.load(source, allow_torchscript=allow_torchscript, **kwargs)

    @property
    def is_random(self) -> bool:
        return self.source.is_random

    def preprocess(self, video: torch.Tensor) -> torch.Tensor:
        """(F, 3, H, W) in [0, 1] -> (1, 3, clip_len, R, R) in [-1, 1]: first clip_len frames, plain bilinear resize (as TF's)."""
        if video.ndim != 4 or video.shape[1] != 3:
            raise ValueError(f"I3D: expected a video (F, 3, H, W), got shape {tuple(video.shape)}")
        if video.shape[0] < self.clip_len:
            raise ValueError(f"I3D: FVD needs at least {self.clip_len} frames per video, got {video.shape[0]}")
        clip = video[: self.clip_len].float()
        clip = F.interpolate(
            clip, size=(self.resolution, self.resolution), mode="bilinear", align_corners=False, antialias=False
        )
        return (clip * 2.0 - 1.0).permute(1, 0, 2, 3).unsqueeze(0)  # (1, 3, T, R, R)

    @torch.no_grad()
    def __call__(self, video: torch.Tensor) -> np.ndarray:
        """Feature vector (D,) of one video."""
        x = self.preprocess(video).to(self.device)
        if self.torchscript:
            out = self.model(x, **self.detector_kwargs)
        else:
            out = self.model(x) if self.feature == "logits" else self.model.pool(x)
        return out.reshape(-1).double().cpu().numpy()
