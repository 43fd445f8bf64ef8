"""LPIPS loaders read checkpoints in the standard key layouts; wrong keys and missing files are clear errors."""

import sys

import pytest
import torch
import torch.nn.functional as F

from smoke_video.eval.lpips import (
    ALEXNET_CHANNELS,
    AlexNetFeatures,
    LPIPSAlex,
    lpips_from_features,
    normalize_channels,
)
from smoke_video.eval.weights import (
    ALEXNET_HUB_FILE,
    ALEXNET_SPEC,
    LPIPS_SPEC,
    CheckpointKeyError,
    MissingWeightsError,
    resolve_weights,
)


def _write_checkpoints(tmp_path, seed=0):
    g = torch.Generator().manual_seed(seed)
    alex = {k: torch.randn(v.shape, generator=g) * 0.05 for k, v in AlexNetFeatures().state_dict().items()}
    alex["classifier.6.bias"] = torch.zeros(10)  # torchvision files carry the classifier; it must be ignored
    lin = {f"lin{i}.model.1.weight": torch.rand(1, c, 1, 1, generator=g) for i, c in enumerate(ALEXNET_CHANNELS)}
    torch.save(alex, tmp_path / ALEXNET_HUB_FILE)
    torch.save(lin, tmp_path / "alex.pth")
    return alex, lin


def test_standard_key_layout_loads(tmp_path):
    alex, lin = _write_checkpoints(tmp_path)
    assert "features.0.weight" in alex and "features.10.bias" in alex  # torchvision's numbering
    model = LPIPSAlex.random(torch.Generator().manual_seed(1))
    model.load_alexnet(tmp_path / ALEXNET_HUB_FILE)
    model.load_lin(tmp_path / "alex.pth")
    torch.testing.assert_close(model.net.features[3].weight, alex["features.3.weight"])
    torch.testing.assert_close(model.lins[4].model[1].weight, lin["lin4.model.1.weight"])
    g = torch.Generator().manual_seed(2)
    a, b = torch.rand(3, 3, 64, 64, generator=g), torch.rand(3, 3, 64, 64, generator=g)
    assert torch.all(model.distance(a, a) == 0)
    d = model.distance(a, b)
    assert torch.all(d > 0)
    torch.testing.assert_close(d, model.distance(b, a))


def test_safetensors_checkpoint(tmp_path):
    from safetensors.torch import save_file

    alex, lin = _write_checkpoints(tmp_path)
    save_file(lin, str(tmp_path / "lin.safetensors"))
    model = LPIPSAlex()
    model.load_lin(tmp_path / "lin.safetensors")
    torch.testing.assert_close(model.lins[0].model[1].weight, lin["lin0.model.1.weight"])


def test_wrong_keys_are_a_clear_error(tmp_path):
    alex, lin = _write_checkpoints(tmp_path)
    alex["features.1.weight"] = alex.pop("features.0.weight")
    torch.save(alex, tmp_path / "bad_alex.pth")
    with pytest.raises(
        CheckpointKeyError, match=r"missing keys: features\.0\.weight.*unexpected keys: features\.1\.weight"
    ):
        LPIPSAlex().load_alexnet(tmp_path / "bad_alex.pth")
    lin["lin0.model.1.weight"] = torch.rand(1, 3, 1, 1)
    torch.save(lin, tmp_path / "bad_lin.pth")
    with pytest.raises(
        CheckpointKeyError, match=r"lin0\.model\.1\.weight: expected \(1, 64, 1, 1\), got \(1, 3, 1, 1\)"
    ):
        LPIPSAlex().load_lin(tmp_path / "bad_lin.pth")


def test_pickle_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"x": Evil()}, tmp_path / "evil.pth")
    with pytest.raises(ValueError, match="weights-only"):
        LPIPSAlex().load_lin(tmp_path / "evil.pth")


def test_distance_is_the_lpips_formula():
    g = torch.Generator().manual_seed(0)
    f0 = [torch.randn(2, c, 3, 3, generator=g) for c in (4, 5)]
    f1 = [torch.randn(2, c, 3, 3, generator=g) for c in (4, 5)]
    w = [torch.rand(1, c, 1, 1, generator=g) for c in (4, 5)]
    n0, n1 = [normalize_channels(f) for f in f0], [normalize_channels(f) for f in f1]
    expected = sum(((a - b) ** 2 * wi).sum(dim=1).mean(dim=(1, 2)) for a, b, wi in zip(n0, n1, w))
    torch.testing.assert_close(lpips_from_features(n0, n1, w), expected)


def test_weights_are_found_in_hub_cache_and_lpips_package(tmp_path, monkeypatch):
    monkeypatch.delenv("SMOKE_VIDEO_ALEXNET_WEIGHTS", raising=False)
    monkeypatch.delenv("SMOKE_VIDEO_LPIPS_WEIGHTS", raising=False)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    with pytest.raises(MissingWeightsError, match=ALEXNET_HUB_FILE.replace(".", r"\.")) as err:
        resolve_weights(ALEXNET_SPEC)
    assert "--alexnet-weights" in str(err.value) and str(tmp_path / "torch" / "hub" / "checkpoints") in str(err.value)
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    (hub / ALEXNET_HUB_FILE).write_bytes(b"x")
    assert resolve_weights(ALEXNET_SPEC).path == hub / ALEXNET_HUB_FILE
    # a fake `lpips` package whose import would fail: it is located, never imported
    pkg = tmp_path / "site" / "lpips"
    (pkg / "weights" / "v0.1").mkdir(parents=True)
    (pkg / "__init__.py").write_text("raise ImportError('lpips must not be imported')\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    with pytest.raises(MissingWeightsError, match="alex.pth"):
        resolve_weights(LPIPS_SPEC)
    (pkg / "weights" / "v0.1" / "alex.pth").write_bytes(b"x")
    assert resolve_weights(LPIPS_SPEC).path == pkg / "weights" / "v0.1" / "alex.pth"
    assert "lpips" not in sys.modules
    with pytest.raises(MissingWeightsError, match="is not a file"):
        resolve_weights(LPIPS_SPEC, tmp_path / "nope.pth")


def _reference_lpips(model: LPIPSAlex, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """LPIPS(net='alex', version='0.1') of Zhang et al. 2018 written out op by op with the model's weights."""
    shift = torch.tensor([-0.030, -0.088, -0.188]).view(1, 3, 1, 1)  # ScalingLayer of the LPIPS code
    scale = torch.tensor([0.458, 0.448, 0.450]).view(1, 3, 1, 1)
    conv = [m for m in model.net.features if isinstance(m, torch.nn.Conv2d)]

    def relus(x):  # torchvision AlexNet relu1..relu5
        x = (2.0 * x - 1.0 - shift) / scale  # [0, 1] -> [-1, 1] -> ScalingLayer
        r1 = F.relu(F.conv2d(x, conv[0].weight, conv[0].bias, stride=4, padding=2))
        r2 = F.relu(F.conv2d(F.max_pool2d(r1, 3, 2), conv[1].weight, conv[1].bias, padding=2))
        r3 = F.relu(F.conv2d(F.max_pool2d(r2, 3, 2), conv[2].weight, conv[2].bias, padding=1))
        r4 = F.relu(F.conv2d(r3, conv[3].weight, conv[3].bias, padding=1))
        r5 = F.relu(F.conv2d(r4, conv[4].weight, conv[4].bias, padding=1))
        return [f / (torch.sqrt(torch.sum(f**2, dim=1, keepdim=True)) + 1e-10) for f in (r1, r2, r3, r4, r5)]

    total = torch.zeros(len(a))
    for k, (f0, f1) in enumerate(zip(relus(a), relus(b))):
        total += F.conv2d((f0 - f1) ** 2, model.lins[k].model[1].weight).mean(dim=(1, 2, 3))  # 1x1 lin, spatial mean
    return total


def test_lpips_matches_the_reference_computation():
    g = torch.Generator().manual_seed(3)
    model = LPIPSAlex.random(g)
    a, b = torch.rand(2, 3, 64, 80, generator=g), torch.rand(2, 3, 64, 80, generator=g)
    b[1] = (a[1] + 0.05 * torch.randn(3, 64, 80, generator=g)).clamp(0, 1)  # a near pair and a far pair
    expected = _reference_lpips(model, a, b)
    torch.testing.assert_close(model.distance(a, b, chunk=1), expected, rtol=1e-5, atol=1e-7)
    assert expected[1] < expected[0]
