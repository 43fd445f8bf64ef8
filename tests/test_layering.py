"""The layering is visible and kept: library modules import at the top, light modules stay light."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("smoke_video", "sim", "pipelines", "eval")  # cli/ (and train/ entry points) may import lazily


def _function_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, (ast.Import, ast.ImportFrom)):
                    found.append(f"{path.relative_to(ROOT)}:{sub.lineno} in {node.name}: {ast.unparse(sub)}")
    return found


def test_library_modules_import_only_at_the_top():
    files = [p for folder in LIBRARY for p in (ROOT / folder).rglob("*.py")]
    assert len(files) > 40
    assert [hit for path in files for hit in _function_imports(path)] == []


@pytest.mark.parametrize(
    "module, absent",
    [
        ("smoke_video.sim.dataset_reader", ("smoke_video.sim.dataset_build", "numba")),  # the reader needs no builder
        ("smoke_video.pipelines.presets", ("torch",)),  # preset data: plain Python
    ],
)
def test_light_modules_stay_light(module, absent):
    code = f"import sys, {module}; print([m for m in {absent!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "[]"


# Layer -> the smoke_video sub-packages it may import. smoke_video/ is the shared core (conventions, models);
# sim/ builds on it; pipelines/ on it and sim/ (the physics guide); eval/ on those; train/ on those; studio/ (the web app) on the pipelines;
# cli/ on everything.
LAYERS = {
    "smoke_video": {"core"},
    "sim": {"core", "sim"},
    "pipelines": {"core", "sim", "pipelines"},  # the video stage's physics guide runs our simulator
    "eval": {"core", "sim", "pipelines", "eval"},  # eval reads our datasets and measures pipelines
    "train": {"core", "sim", "pipelines", "eval", "train"},
    "studio": {"core", "sim", "pipelines", "studio"},  # the web app; it runs `simulate` as a child process
    "cli": {"core", "sim", "pipelines", "eval", "train", "studio", "cli"},
}
SUBPACKAGES = ("sim", "pipelines", "eval", "train", "studio", "cli")

SHIPPED_PIPELINES = ROOT / "smoke_video" / "pretrained"


def _layer_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in SUBPACKAGES else "core"


def test_each_layer_imports_only_the_layers_below():
    bad = []
    for folder, allowed in LAYERS.items():
        for path in (ROOT / folder).rglob("*.py"):
            if SHIPPED_PIPELINES in path.parents:
                continue  # a shipped pipeline folder's shim is diffusers' custom-code file, data of that folder
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
                names += [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
                for name in names:
                    if name.startswith("smoke_video") and _layer_of(name) not in allowed:
                        bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert bad == []


def test_the_tree_shows_the_layers():
    """The shared core (smoke_video/) holds no command line: the CLI is its own top-level folder."""
    assert not (ROOT / "smoke_video" / "cli").exists() and (ROOT / "cli" / "main.py").is_file()
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert '"smoke_video.cli" = "cli"' in pyproject


def test_cli_help_imports_no_torch():
    code = "import sys; from smoke_video.cli.main import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "False"
