"""cli/deferred_inits.py: the console script's process runs the eager package `__init__`s of diffusers and
transformers only when something asks for them, and everything still imports and behaves as before."""

import json
import os
import subprocess
import sys

from smoke_video.cli.deferred_inits import DEFERRED, defer_package_inits


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )


def test_submodules_import_without_the_package_init_and_any_other_name_runs_it():
    code = """
import json, sys
from smoke_video.cli.deferred_inits import defer_package_inits
deferred = defer_package_inits()
from diffusers import AutoencoderKL, UNet2DConditionModel  # what the pipelines use, through diffusers' lazy top level
import transformers.models.clip.modeling_clip
before = {
    "deferred": deferred,
    "unet_3d_loaded": "diffusers.models.unets.unet_3d_condition" in sys.modules,
    "sd3_loaded": "diffusers.models.transformers.transformer_sd3" in sys.modules,
    "bert_loaded": "transformers.models.bert" in sys.modules,
    "peft_hooks_loaded": "diffusers.hooks.layerwise_casting" in sys.modules,
}
from diffusers.models.unets import UNet3DConditionModel       # a name only the package's __init__ binds
from diffusers.models.transformers import SD3Transformer2DModel
import diffusers.models.unets as unets, transformers
after = {
    "unet_3d": UNet3DConditionModel.__name__,
    "sd3": SD3Transformer2DModel.__name__,
    "same_class": unets.UNet2DConditionModel is UNet2DConditionModel,
    "bert": transformers.models.bert.BertModel.__name__,  # transformers.models' own lazy module, once run
    "hooks": __import__("diffusers.hooks", fromlist=["apply_layerwise_casting"]).apply_layerwise_casting.__name__,
}
print(json.dumps({"before": before, "after": after}))
"""
    done = run_python(code)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["before"] == {
        "deferred": list(DEFERRED),
        "unet_3d_loaded": False,
        "sd3_loaded": False,
        "bert_loaded": False,
        "peft_hooks_loaded": False,
    }
    assert report["after"] == {
        "unet_3d": "UNet3DConditionModel",
        "sd3": "SD3Transformer2DModel",
        "same_class": True,
        "bert": "BertModel",
        "hooks": "apply_layerwise_casting",
    }


def test_a_package_imported_already_is_left_alone():
    import diffusers.models.unets  # noqa: F401 (imported by the test session anyway)

    before = sys.modules["diffusers.models.unets"]
    assert "diffusers.models.unets" not in defer_package_inits(("diffusers.models.unets",))  # only this one: the
    # test session's own imports stay as they are
    assert sys.modules["diffusers.models.unets"] is before


def test_a_package_not_installed_is_skipped():
    assert defer_package_inits(("no_such_top_package_xyz.sub",)) == []
    assert "no_such_top_package_xyz.sub" not in sys.modules


def test_the_console_script_defers_and_generates_the_same_video(tmp_path):
    """`entry()` (deferred) and `main()` (not) write the same files for the same tiny-preset call."""
    outs = {}
    for name, call in {"entry": "entry()", "main": "sys.exit(main(sys.argv[1:]))"}.items():
        out = tmp_path / name
        args = ["generate", "--pipeline", "tiny", "--example", "swirl", "--out", str(out), "--num-frames", "4"]
        code = (
            f"import sys; from smoke_video.cli.main import entry, main; sys.argv = ['smoke-video', *{args!r}]; {call}"
        )
        done = run_python(code)
        assert done.returncode == 0, done.stderr[-2000:]
        outs[name] = out
    for file in ("psi.npy", "first_frame.png", "video.mp4"):
        assert (outs["entry"] / file).read_bytes() == (outs["main"] / file).read_bytes(), file
