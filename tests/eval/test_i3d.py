"""InceptionI3d: standard (pytorch-i3d) key layout, state dict / safetensors / TorchScript loading, preprocessing."""

import pytest
import torch

from smoke_video.eval.i3d import I3DFeatureExtractor, InceptionI3d, is_torchscript, load_i3d_state_dict
from smoke_video.eval.weights import CheckpointKeyError, WeightsSource


@pytest.fixture(scope="module")
def random_i3d():
    return InceptionI3d().init_random(torch.Generator().manual_seed(0)).eval()


def _src(path):
    return WeightsSource("I3D (Kinetics-400)", path, "flag")


def test_key_layout_is_pytorch_i3d(random_i3d):
    keys = set(random_i3d.state_dict())
    for key in (
        "Conv3d_1a_7x7.conv3d.weight",
        "Conv3d_1a_7x7.bn.running_var",
        "Mixed_3b.b1b.conv3d.weight",
        "Mixed_5c.b3b.bn.bias",
        "logits.conv3d.weight",
        "logits.conv3d.bias",
    ):
        assert key in keys
    assert random_i3d.state_dict()["Conv3d_1a_7x7.conv3d.weight"].shape == (64, 3, 7, 7, 7)
    assert random_i3d.state_dict()["logits.conv3d.weight"].shape == (400, 1024, 1, 1, 1)


def test_state_dict_round_trip(tmp_path, random_i3d):
    from safetensors.torch import save_file

    state = {
        k: v for k, v in random_i3d.state_dict().items() if not k.endswith("num_batches_tracked")
    }  # older files lack these
    torch.save(state, tmp_path / "i3d_pretrained_400.pt")
    save_file(state, str(tmp_path / "i3d.safetensors"))
    video = torch.rand(16, 3, 40, 40, generator=torch.Generator().manual_seed(1))
    ref = I3DFeatureExtractor(random_i3d, _src(None), "x", resolution=32)(video)
    assert ref.shape == (400,)
    for name in ("i3d_pretrained_400.pt", "i3d.safetensors"):
        ext = I3DFeatureExtractor.load(_src(tmp_path / name), resolution=32)
        assert not ext.is_random
        torch.testing.assert_close(torch.from_numpy(ext(video)), torch.from_numpy(ref), rtol=1e-5, atol=1e-5)
    pool = I3DFeatureExtractor.load(_src(tmp_path / "i3d.safetensors"), resolution=32, feature="pool")(video)
    assert pool.shape == (1024,)


def test_wrong_keys_are_a_clear_error(tmp_path, random_i3d):
    state = dict(random_i3d.state_dict())
    state["Mixed_3b.branch0.conv3d.weight"] = state.pop("Mixed_3b.b0.conv3d.weight")
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(
        CheckpointKeyError, match=r"missing keys: Mixed_3b\.b0\.conv3d\.weight.*unexpected keys: Mixed_3b\.branch0"
    ):
        load_i3d_state_dict(tmp_path / "bad.pt")


class _TinyDetector(torch.nn.Module):
    def forward(
        self, x: torch.Tensor, rescale: bool = False, resize: bool = False, return_features: bool = False
    ) -> torch.Tensor:
        return torch.cat([x.mean(dim=(2, 3, 4)), x.amax(dim=(2, 3, 4))], dim=1)  # (B, 6)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_detector(tmp_path):
    torch.jit.script(_TinyDetector()).save(str(tmp_path / "i3d_torchscript.pt"))
    torch.save({"a": torch.zeros(1)}, tmp_path / "plain.pt")
    assert is_torchscript(tmp_path / "i3d_torchscript.pt") and not is_torchscript(tmp_path / "plain.pt")
    ext = I3DFeatureExtractor.load(_src(tmp_path / "i3d_torchscript.pt"), allow_torchscript=True, resolution=32)
    video = torch.full((17, 3, 20, 24), 0.75)
    feats = ext(video)
    torch.testing.assert_close(
        torch.from_numpy(feats), torch.full((6,), 0.5, dtype=torch.float64)
    )  # 0.75 -> 0.5 in [-1, 1]


class _PlainDetector(torch.nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean(dim=(2, 3, 4))  # (B, 3)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_call_arguments(tmp_path):
    """StyleGAN-V's (rescale, resize, return_features) only where the detector's forward takes them."""
    torch.jit.script(_TinyDetector()).save(str(tmp_path / "stylegan_v.pt"))
    torch.jit.script(_PlainDetector()).save(str(tmp_path / "plain.pt"))
    stylegan_v = I3DFeatureExtractor.load(_src(tmp_path / "stylegan_v.pt"), allow_torchscript=True, resolution=32)
    plain = I3DFeatureExtractor.load(_src(tmp_path / "plain.pt"), allow_torchscript=True, resolution=32)
    assert stylegan_v.detector_kwargs == {"rescale": False, "resize": False, "return_features": True}
    assert plain.detector_kwargs == {} and plain(torch.full((16, 3, 8, 8), 1.0)).tolist() == [1.0, 1.0, 1.0]


def test_preprocessing():
    """FVD reference preprocessing at the standard 224 px: first 16 frames, plain bilinear resize, [-1, 1]."""
    ext = I3DFeatureExtractor(torch.nn.Identity(), _src(None), "x")  # preprocessing only, no network
    g = torch.Generator().manual_seed(0)
    video = torch.rand(18, 3, 448, 448, generator=g)  # (F, 3, H, W)
    clip = ext.preprocess(video)
    assert clip.shape == (1, 3, 16, 224, 224)  # (B, C, T, H, W)
    # halving with half-pixel bilinear sampling (TF resize_bilinear / F.interpolate without anti-aliasing) is
    # the mean of each 2x2 block; an anti-aliased resize would blur over a wider window
    block_mean = video[:16].reshape(16, 3, 224, 2, 224, 2).mean(dim=(3, 5))  # (T, 3, 224, 224)
    torch.testing.assert_close(clip[0], (2.0 * block_mean - 1.0).permute(1, 0, 2, 3), rtol=0, atol=1e-5)
    squashed = ext.preprocess(torch.ones(16, 3, 50, 70))
    assert squashed.shape == (1, 3, 16, 224, 224)  # non-square: squashed, no crop
    torch.testing.assert_close(squashed, torch.ones_like(squashed), rtol=0, atol=1e-6)  # 1 ulp off with 1 thread
    with pytest.raises(ValueError, match="at least 16 frames"):
        ext.preprocess(torch.rand(15, 3, 32, 32))


def test_standard_input_reaches_the_2x7x7_pool(random_i3d):
    """At 224 px x 16 frames Mixed_5c is (2, 7, 7), exactly the original average pool: one 400-d logit vector."""
    shapes = []
    hook = random_i3d.Mixed_5c.register_forward_hook(lambda m, i, o: shapes.append(tuple(o.shape)))
    try:
        ext = I3DFeatureExtractor(random_i3d, _src(None), "x")
        feats = ext(torch.rand(16, 3, 64, 64, generator=torch.Generator().manual_seed(3)))
    finally:
        hook.remove()
    assert shapes == [(1, 1024, 2, 7, 7)] and feats.shape == (400,) and feats.std() > 0
