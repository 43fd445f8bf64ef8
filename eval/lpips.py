"""LPIPS, AlexNet variant v0.1 (Zhang et al. 2018): feature extractor class + pure distance on features.

The backbone is torchvision's AlexNet `features` (key layout `features.0.weight` ...), the
calibration is LPIPS v0.1's `lin{k}.model.1.weight` (1x1 convs, one per ReLU stage). Inputs are
RGB in [0, 1], mapped to [-1, 1] and then through LPIPS' ScalingLayer.
"""

from __future__ import annotations

import os

import torch
from torch import nn

from smoke_video.eval.weights import ALEXNET_SPEC, LPIPS_SPEC, WeightsSource, check_keys, read_state_dict


ALEXNET_CHANNELS = (64, 192, 384, 256, 256)  # channels of relu1..relu5
LPIPS_SHIFT = (-0.030, -0.088, -0.188)  # LPIPS ScalingLayer
LPIPS_SCALE = (0.458, 0.448, 0.450)
NORM_EPS = 1e-10  # LPIPS normalize_tensor eps


class AlexNetFeatures(nn.Module):
    """Convolutional part of AlexNet (Krizhevsky 2014 'one weird trick' variant, as in torchvision); returns relu1..relu5."""

    TAPS = (1, 4, 7, 9, 11)  # indices in `features` whose outputs LPIPS compares

    def __init__(self) -> None:
        super().__init__()
        c = ALEXNET_CHANNELS
        self.features = nn.Sequential(
            nn.Conv2d(3, c[0], kernel_size=11, stride=4, padding=2),
            nn.ReLU(inplace=False),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(c[0], c[1], kernel_size=5, padding=2),
            nn.ReLU(inplace=False),
            nn.MaxPool2d(kernel_size=3, stride=2),
            nn.Conv2d(c[1], c[2], kernel_size=3, padding=1),
            nn.ReLU(inplace=False),
            nn.Conv2d(c[2], c[3], kernel_size=3, padding=1),
            nn.ReLU(inplace=False),
            nn.Conv2d(c[3], c[4], kernel_size=3, padding=1),
            nn.ReLU(inplace=False),
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        taps = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self.TAPS:
                taps.append(x)
        return taps


class _Lin(nn.Module):
    """LPIPS NetLinLayer: dropout then a 1x1 conv to one channel (key `model.1.weight`)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.model = nn.Sequential(nn.Dropout(), nn.Conv2d(channels, 1, kernel_size=1, bias=False))


def normalize_channels(feature: torch.Tensor) -> torch.Tensor:
    """Unit-normalise each spatial feature vector over channels (LPIPS normalize_tensor)."""
    return feature / (feature.pow(2).sum(dim=1, keepdim=True).sqrt() + NORM_EPS)


def lpips_from_features(
    feats0: list[torch.Tensor], feats1: list[torch.Tensor], lin_weights: list[torch.Tensor]
) -> torch.Tensor:
    """LPIPS distance (N,) from channel-normalised features: sum over layers of the spatial mean of w·(f0 - f1)²."""
    if not (len(feats0) == len(feats1) == len(lin_weights)):
        raise ValueError(
            f"lpips_from_features: expected equal layer counts, got {len(feats0)}, {len(feats1)}, {len(lin_weights)}"
        )
    total = 0.0
    for f0, f1, w in zip(feats0, feats1, lin_weights):
        diff = (f0 - f1).pow(2)  # (N, C, h, w)
        total = total + torch.einsum("nchw,c->nhw", diff, w.reshape(-1)).mean(dim=(1, 2))  # (N,)
    return total


class LPIPSAlex(nn.Module):
    """LPIPS (AlexNet, v0.1) as a feature extractor loaded once; `distance(a, b)` on (N, 3, H, W) images in [0, 1]."""

    def __init__(self) -> None:
        super().__init__()
        self.net = AlexNetFeatures()
        self.lins = nn.ModuleList([_Lin(c) for c in ALEXNET_CHANNELS])
        self.register_buffer("shift", torch.tensor(LPIPS_SHIFT).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("scale", torch.tensor(LPIPS_SCALE).view(1, 3, 1, 1), persistent=False)
        self.sources: tuple[WeightsSource, ...] = ()
        self.eval().requires_grad_(False)

    @classmethod
    def from_sources(cls, alexnet: WeightsSource, lin: WeightsSource, generator: torch.Generator) -> LPIPSAlex:
        """Torchvision AlexNet (classifier.* ignored) + LPIPS v0.1 alex.pth from files; a random-init source stays random."""
        model = cls.random(generator)
        if not alexnet.is_random:
            model.load_alexnet(alexnet.path)
        if not lin.is_random:
            model.load_lin(lin.path)
        model.sources = (alexnet, lin)
        return model

    @classmethod
    def random(cls, generator: torch.Generator) -> LPIPSAlex:
        """Random-init backbone and calibration (for tests and timing only; never a real LPIPS value)."""
        model = cls()
        with torch.no_grad():
            for conv in model.net.features:
                if isinstance(conv, nn.Conv2d):
                    fan_in = conv.weight[0].numel()
                    conv.weight.copy_(torch.randn(conv.weight.shape, generator=generator) * (2.0 / fan_in) ** 0.5)
                    conv.bias.zero_()
            for lin, c in zip(model.lins, ALEXNET_CHANNELS):
                w = lin.model[1].weight
                w.copy_(torch.rand(w.shape, generator=generator) / c)
        model.sources = (ALEXNET_SPEC.random_init(), LPIPS_SPEC.random_init())
        return model

    @property
    def is_random(self) -> bool:
        return any(s.is_random for s in self.sources)

    def load_alexnet(self, path: str | os.PathLike) -> None:
        state = {k: v for k, v in read_state_dict(path).items() if not k.startswith("classifier.")}
        expected = self.net.state_dict()
        check_keys("torchvision AlexNet", path, expected, state)
        self.net.load_state_dict(state)

    def load_lin(self, path: str | os.PathLike) -> None:
        state = read_state_dict(path)
        expected = {f"lin{i}.model.1.weight": lin.model[1].weight for i, lin in enumerate(self.lins)}
        check_keys("LPIPS v0.1 linear-layer", path, expected, state)
        for i, lin in enumerate(self.lins):
            lin.model[1].weight.data.copy_(state[f"lin{i}.model.1.weight"])

    @torch.no_grad()
    def features(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Channel-normalised relu1..relu5 features of (N, 3, H, W) images in [0, 1]."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"LPIPSAlex: expected (N, 3, H, W) RGB images, got shape {tuple(images.shape)}")
        if min(images.shape[-2:]) < 32:
            raise ValueError(f"LPIPSAlex: expected images of at least 32x32 px, got {tuple(images.shape[-2:])}")
        x = (images.to(self.shift.device).float() * 2.0 - 1.0 - self.shift) / self.scale
        return [normalize_channels(f) for f in self.net(x)]

    @torch.no_grad()
    def distance(self, a: torch.Tensor, b: torch.Tensor, chunk: int = 8) -> torch.Tensor:
        """LPIPS (N,) between two (N, 3, H, W) image batches in [0, 1], `chunk` images at a time."""
        if a.shape != b.shape:
            raise ValueError(f"LPIPSAlex.distance: expected equal shapes, got {tuple(a.shape)} and {tuple(b.shape)}")
        weights = [lin.model[1].weight for lin in self.lins]
        out = [
            lpips_from_features(self.features(a[i : i + chunk]), self.features(b[i : i + chunk]), weights)
            for i in range(0, len(a), chunk)
        ]
        return torch.cat(out).cpu()
