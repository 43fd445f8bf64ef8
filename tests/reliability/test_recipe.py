"""The "From dataset to tables" recipe of docs/cli.md, run as written (with smaller sizes appended to each command)."""

import re
import shlex
from pathlib import Path

from smoke_video.cli.main import main


CLI_DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"
# Flags appended to each command (argparse: a later flag wins), so the recipe runs in about a minute.
SMALLER = {
    "build-dataset": ["--n-scenes=4", "--n-frames=30", "--clip-start=10", "--clip-end=30", "--sample-frames=4"]
    + ["--pairs-per-scene=2", "--val-fraction=0.25", "--test-fraction=0.5", "--workers=1", "--quiet"],
    "generate": ["--num-frames=4", "--steps=2"],
    "eval": ["--no-progress", "--allow-few-frames"],  # generate is shrunk to 4 frames: under half of the clip
}


def recipe_commands() -> list[str]:
    """The shell lines of the page's recipe block (continuations joined)."""
    text = CLI_DOC.read_text(encoding="utf-8")
    section = text.split("## From dataset to tables", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    return [line.strip() for line in block.replace("\\\n", " ").splitlines() if line.strip()]


def test_documented_recipe_from_dataset_to_tables(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    commands = recipe_commands()
    assert [c.split()[1] for c in commands if c.startswith("smoke-video")] == ["build-dataset", "generate", "eval"]
    for command in commands:
        argv = shlex.split(command)
        if argv[0] == "cat":
            tables = Path(argv[1]).read_text()
            continue
        assert argv[0] == "smoke-video", command
        assert main([*argv[1:], *SMALLER[argv[1]]]) == 0, (command, capsys.readouterr().err)
    scenes = sorted(p.name for p in (tmp_path / "outputs/ours").iterdir())
    assert len(scenes) == 2 and all(re.fullmatch(r"s\d{5}", s) for s in scenes)  # one folder per test scene
    assert "| ours |" in tables and "PSNR" in tables and "SSIM" in tables
    per_video = (tmp_path / "outputs/eval/per_video.csv").read_text().splitlines()
    assert sum(line.startswith("ours,") for line in per_video) == 2
    assert all(any(line.startswith(f"ours,{s},") for line in per_video) for s in scenes)
