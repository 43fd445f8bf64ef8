"""Training refuses what it would otherwise do silently: a --data folder that is not a dataset, a resume with
other arguments (unless --allow_changed_args, then recorded from that step on), a damaged scene named before any
step, and a failed stage's real error instead of its log's last progress-bar line."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from smoke_video.cli.main import main as cli_main
from smoke_video.train import train_autoencoder


AE = ["--target", "psi", "--num_validation_samples", 2, "--latent_stat_samples", 8]


def _train_scene(root: Path) -> str:
    lines = (root / "manifest.jsonl").read_text().splitlines()
    return next(e["scene"] for e in map(json.loads, lines) if e["split"] == "train")


def _killed_run(dataset: Path, out: Path, run_script, quick) -> list:
    """A run stopped after its checkpoint at step 2 of 4 (final/ not written yet), as a kill leaves it."""
    argv = ["--data", dataset, "--output_dir", out, *quick, "--max_train_steps", 4, *AE]
    run_script(train_autoencoder, argv)
    shutil.rmtree(out / "final")
    shutil.rmtree(out / "checkpoint-4")
    return argv + ["--resume_from_checkpoint", "latest"]


def case_data_not_a_dataset(tmp, dataset, run_script, quick, capsys):
    data = tmp / "data"
    data.mkdir()
    (data / "README.txt").write_text("my notes\n")
    code = cli_main(["train", "--recipe", "cpu", "--data", str(data), "--out", str(tmp / "run")])
    assert code == 2 and sorted(p.name for p in data.iterdir()) == ["README.txt"]
    return capsys.readouterr().err, ["--data", "README.txt", "expected a dataset"]


def case_resume_with_changed_args(tmp, dataset, run_script, quick, capsys):
    argv = _killed_run(dataset, tmp / "run", run_script, quick)
    with pytest.raises(ValueError) as info:
        run_script(train_autoencoder, argv + ["--learning_rate", 2e-3, "--seed", 5])
    assert not (tmp / "run" / "final").exists()
    return str(info.value), ["learning_rate: 0.001 -> 0.002", "seed: 0 -> 5", "--allow_changed_args", "checkpoint-2"]


def case_resume_allowed_is_recorded(tmp, dataset, run_script, quick, capsys):
    argv = _killed_run(dataset, tmp / "run", run_script, quick)
    run_script(train_autoencoder, argv + ["--learning_rate", 2e-3, "--allow_changed_args"])
    training = json.loads((tmp / "run" / "final" / "training.json").read_text())
    changes = training["arg_changes"]
    assert changes == [{"from_step": 2, "changed": {"learning_rate": [0.001, 0.002]}}], changes
    return json.dumps(training), ["arg_changes", "from_step"]


def _damaged_copy(dataset: Path, tmp: Path, damage) -> Path:
    root = tmp / "data"
    shutil.copytree(dataset, root)
    damage(root / "scenes" / _train_scene(root))
    return root


def _nan_psi(scene: Path) -> None:
    psi = np.load(scene / "psi.npy")
    psi[1, 3, 3] = np.nan
    np.save(scene / "psi.npy", psi)


def _truncate_sketch_zip(scene: Path) -> None:
    data = (scene / "sketch.zip").read_bytes()
    (scene / "sketch.zip").write_bytes(data[: len(data) // 2])


def _damaged_scene_case(damage, file: str):
    def case(tmp, dataset, run_script, quick, capsys):
        root = _damaged_copy(dataset, tmp, damage)
        with pytest.raises(ValueError) as info:
            run_script(train_autoencoder, ["--data", root, "--output_dir", tmp / "run", *quick, *AE])
        assert not list((tmp / "run").glob("checkpoint-*")), "trained before naming the scene"
        return str(info.value), [_train_scene(root), file, "expected"]

    return case


def case_failed_stage_shows_its_error(tmp, dataset, run_script, quick, capsys):
    from smoke_video.train.recipe import failure_reason

    log = (
        "$ python -m smoke_video.train.train_video ...\n"
        "Traceback (most recent call last):\n"
        '  File "x.py", line 3, in <module>\n'
        "    main()\n"
        "smoke_video.sim.dataset_reader.DatasetError: scenes/s0001/rgb.zip: expected a zip of PNG frames\n"
        "steps:  40%|████      | 2/5 [00:01<00:02,  1.50it/s]\r"
        "steps:  40%|████      | 2/5 [00:01<00:02,  1.50it/s]\n"
    )
    return failure_reason(log), ["DatasetError", "rgb.zip"]


CASES = {
    "data-folder-not-a-dataset": case_data_not_a_dataset,
    "resume-with-changed-args": case_resume_with_changed_args,
    "resume-allowed-is-recorded": case_resume_allowed_is_recorded,
    "nan-in-psi-npy": _damaged_scene_case(_nan_psi, "psi.npy"),
    "truncated-sketch-zip": _damaged_scene_case(_truncate_sketch_zip, "sketch.zip"),
    "failed-stage-shows-its-error": case_failed_stage_shows_its_error,
}


@pytest.mark.parametrize("case", list(CASES.values()), ids=list(CASES))
def test_training_refuses_what_it_did_silently(case, tmp_path, micro_dataset, run_script, quick, capsys):
    message, needles = case(tmp_path, micro_dataset, run_script, quick, capsys)
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    assert "%|" not in message
