"""The layering is visible and kept: library modules import at the top, light modules stay light."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("smoke_video", "sim", "pipelines", "eval")  # the CLI (and train/ entry points) may import lazily
CLI = ROOT / "smoke_video" / "cli"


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
    files = [p for folder in LIBRARY for p in (ROOT / folder).rglob("*.py") if CLI not in p.parents]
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


def test_cli_help_imports_no_torch():
    code = "import sys; from smoke_video.cli.main import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "False"
