"""The shared training modules: --config loading, checkpoint hooks + exact resume, run logs, validation metrics."""

import argparse
import json

import pytest
import torch
from diffusers import ModelMixin
from diffusers.configuration_utils import ConfigMixin, register_to_config
from diffusers.training_utils import EMAModel
from torch.utils.data import TensorDataset

from smoke_video.train import args as train_args
from smoke_video.train import checkpointing as ckpt
from smoke_video.train import metrics, runtime
from smoke_video.train.validation import JsonlLog, isolated_rng


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    train_args.add_common_args(p)
    p.add_argument("--target", type=str, default="psi", choices=["psi", "frame"])
    return p


# ---- arguments -------------------------------------------------------------------------------------------------


def test_config_file_sets_defaults_and_the_command_line_wins(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("data: /d\noutput_dir: /o\nlearning_rate: 3.0e-4\ntarget: frame\nuse_ema: true\nseed: 5\n")
    args = train_args.parse_with_config(parser(), ["--config", str(config), "--seed", "7"])
    assert (args.data, args.output_dir, args.learning_rate, args.target, args.use_ema) == (
        "/d",
        "/o",
        3e-4,
        "frame",
        True,
    )
    assert args.seed == 7  # CLI wins
    assert args.lr_scheduler == "cosine" and args.max_grad_norm == 1.0 and args.checkpoints_total_limit == 2


def test_saved_config_round_trips_as_config(tmp_path):
    args = train_args.parse_with_config(parser(), ["--data", str(tmp_path), "--output_dir", str(tmp_path / "o")])
    (tmp_path / "config.json").write_text(json.dumps({"height": 32, "seed": 1}))
    record = train_args.save_resolved_config(args, "train_x.py", stage="psi")
    saved = tmp_path / "o" / train_args.TRAIN_CONFIG
    assert json.loads(saved.read_text()) == record
    assert record["_script"] == "train_x.py" and record["_stage"] == "psi"
    assert len(record["_dataset_config_sha256"]) == 64
    again = train_args.parse_with_config(parser(), ["--config", str(saved)])
    assert vars(again) == {**vars(args), "config": str(saved)}


@pytest.mark.parametrize(
    "text, match",
    [
        ("learning_rat: 1.0\n", r"unknown \['learning_rat'\]"),
        ("target: sketch\n", r"target: expected one of \['psi', 'frame'\]"),
        ("seed: 1.5\n", "seed: expected int"),
        ("use_ema: 1\n", "use_ema: expected true or false"),
        ("- 1\n", "expected a mapping"),
    ],
)
def test_bad_config_files_say_what_was_expected(tmp_path, text, match):
    config = tmp_path / "c.yaml"
    config.write_text(text)
    with pytest.raises(ValueError, match=match):
        train_args.parse_with_config(parser(), ["--config", str(config), "--data", "d", "--output_dir", "o"])


def test_missing_required_and_bad_ranges(capsys):
    with pytest.raises(SystemExit):
        train_args.parse_with_config(parser(), ["--data", "d"])
    assert "--output_dir" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--gradient_accumulation_steps: expected an integer >= 1, got 0"):
        train_args.parse_with_config(
            parser(), ["--data", "d", "--output_dir", "o", "--gradient_accumulation_steps", "0"]
        )


# ---- checkpoint hooks and exact resume -------------------------------------------------------------------------


class TinyModel(ModelMixin, ConfigMixin):
    @register_to_config
    def __init__(self, width: int = 8, dropout: float = 0.5):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(3, width), torch.nn.Dropout(dropout), torch.nn.Linear(width, 1))

    def forward(self, x):
        return self.net(x)


def run(output_dir, max_steps, resume=None, accumulation=1, use_ema=True, limit=2):
    """A training loop in the scripts' shape; returns the per-step losses it computed."""
    argv = ["--data", str(output_dir), "--output_dir", str(output_dir), "--train_batch_size", "4"]
    argv += ["--max_train_steps", str(max_steps), "--checkpointing_steps", "2", "--learning_rate", "0.05"]
    argv += ["--gradient_accumulation_steps", str(accumulation), "--checkpoints_total_limit", str(limit)]
    argv += ["--lr_warmup_steps", "1"] + (["--resume_from_checkpoint", resume] if resume else [])
    args = train_args.parse_with_config(parser(), argv)
    accelerator = runtime.make_accelerator(args)
    torch.manual_seed(args.seed)
    model = TinyModel()
    frozen = torch.nn.Linear(3, 3)
    frozen.requires_grad_(False)
    frozen_before = {k: v.clone() for k, v in frozen.state_dict().items()}
    ema = EMAModel(model.parameters(), decay=0.9, model_cls=TinyModel, model_config=model.config) if use_ema else None
    ckpt.register_checkpoint_hooks(accelerator, {"model": ckpt.CheckpointedModel(model, ema=ema)})
    g = torch.Generator().manual_seed(123)
    data = TensorDataset(torch.randn(18, 3, generator=g), torch.randn(18, 1, generator=g))  # 4 batches per epoch
    loader = runtime.make_dataloader(data, args)
    optimizer = runtime.make_optimizer(runtime.trainable_parameters(model), args)
    scheduler = runtime.make_lr_scheduler(optimizer, args, accelerator)
    model, optimizer, loader, scheduler = accelerator.prepare(model, optimizer, loader, scheduler)
    path = ckpt.find_checkpoint(args.output_dir, args.resume_from_checkpoint)
    state = ckpt.load_checkpoint(accelerator, path) if path else None
    global_step, first_epoch, skip = runtime.resume_position(state)
    losses = {}
    for epoch in range(first_epoch, runtime.num_epochs(args, len(loader))):
        loader.set_epoch(epoch)
        active = accelerator.skip_first_batches(loader, skip) if epoch == first_epoch and skip else loader
        batch_in_epoch = skip if epoch == first_epoch else 0
        for x, y in active:
            with accelerator.accumulate(model):
                noise = torch.randn_like(y) * 0.1  # the global RNG, restored by load_state
                loss = torch.nn.functional.mse_loss(model(x + frozen(x) * 0), y + noise)
                accelerator.backward(loss)
                optimizer.step()
                scheduler.step()
                optimizer.zero_grad()
            batch_in_epoch += 1
            if accelerator.sync_gradients:
                global_step += 1
                if ema is not None:
                    ema.step(model.parameters())
                losses[global_step] = loss.item()
                if global_step % args.checkpointing_steps == 0:
                    ckpt.save_checkpoint(
                        accelerator,
                        args.output_dir,
                        global_step,
                        {"epoch": epoch, "batch_in_epoch": batch_in_epoch},
                        limit,
                    )
                    with isolated_rng():
                        torch.randn(5)  # validation after the save: its sampling must not shift the training noise
            if global_step >= args.max_train_steps:
                break
        if global_step >= args.max_train_steps:
            break
    assert all(torch.equal(v, frozen.state_dict()[k]) for k, v in frozen_before.items())
    return losses, accelerator.unwrap_model(model), ema


@pytest.mark.parametrize("accumulation", [1, 3])
def test_resume_reproduces_the_uninterrupted_loss_sequence(tmp_path, accumulation):
    full, model, ema = run(tmp_path / "full", 6, accumulation=accumulation, limit=3)
    assert len(full) == 6 and len(set(full.values())) == 6
    # resume from step 2 of the same run (same schedule), as the recipe does after a kill
    resumed, model2, ema2 = run(
        tmp_path / "full", 6, resume=str(tmp_path / "full" / "checkpoint-2"), accumulation=accumulation
    )
    assert sorted(resumed) == [3, 4, 5, 6]
    for step in resumed:
        assert resumed[step] == pytest.approx(full[step], rel=1e-6, abs=1e-9), step
    for a, b in zip(model.parameters(), model2.parameters()):
        assert torch.allclose(a, b, atol=1e-6)
    for a, b in zip(ema.shadow_params, ema2.shadow_params):
        assert torch.allclose(a, b, atol=1e-6)


def test_saving_a_checkpoint_with_an_ema_leaves_the_training_noise_alone(tmp_path):
    # EMAModel.save_pretrained builds a model (a random init) inside the save hook: the losses after a checkpoint
    # must still be those of a run with no EMA.
    with_ema, _, _ = run(tmp_path / "ema", 6, use_ema=True)
    without, _, _ = run(tmp_path / "plain", 6, use_ema=False)
    assert with_ema == pytest.approx(without, rel=1e-6, abs=1e-9)


def test_checkpoints_are_save_pretrained_folders_rotated_and_latest_is_found(tmp_path):
    run(tmp_path, 6, limit=2)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["checkpoint-4", "checkpoint-6"]
    latest = ckpt.find_checkpoint(tmp_path, "latest")
    assert latest.name == "checkpoint-6"
    assert TinyModel.from_pretrained(latest / "model").config.width == 8  # a save_pretrained folder
    assert TinyModel.from_pretrained(latest / "model_ema") is not None
    assert not (latest / "model.safetensors").exists()  # the hook took the weights over from accelerate
    state = json.loads((latest / ckpt.TRAINING_STATE).read_text())
    assert state["global_step"] == 6 and {"epoch", "batch_in_epoch"} <= set(state)
    (tmp_path / "checkpoint-8.tmp").mkdir()  # a save cut by a kill: never resumed from
    assert ckpt.find_checkpoint(tmp_path, "latest").name == "checkpoint-6"
    assert ckpt.find_checkpoint(tmp_path / "empty", "latest") is None and ckpt.find_checkpoint(tmp_path, None) is None
    with pytest.raises(ValueError, match="complete checkpoint-N folder"):
        ckpt.find_checkpoint(tmp_path, str(tmp_path / "checkpoint-8.tmp"))


def test_save_final_is_atomic_and_replaces(tmp_path):
    from accelerate import Accelerator

    acc = Accelerator(cpu=True)
    ckpt.save_final(acc, tmp_path, lambda d: TinyModel(width=4).save_pretrained(d), {"steps": 1})
    assert TinyModel.from_pretrained(tmp_path / "final").config.width == 4
    assert json.loads((tmp_path / "final" / ckpt.TRAINING_JSON).read_text()) == {"steps": 1}

    def failing(folder):
        TinyModel(width=2).save_pretrained(folder)
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        ckpt.save_final(acc, tmp_path, failing, {"steps": 2})
    assert TinyModel.from_pretrained(tmp_path / "final").config.width == 4  # the old final/ is untouched


# ---- logs and metrics ------------------------------------------------------------------------------------------


def test_jsonl_log_on_resume_keeps_only_the_steps_up_to_the_checkpoint(tmp_path):
    log = JsonlLog(tmp_path / "log.jsonl")
    for step in range(1, 6):
        log.append({"step": step, "loss": torch.tensor(1.0 / step), "nan": float("nan")})
    with open(tmp_path / "log.jsonl", "a") as f:
        f.write('{"step": 6, "lo')  # cut by a kill
    assert [r["step"] for r in JsonlLog(tmp_path / "log.jsonl", resume_step=3).read()] == [1, 2, 3]
    assert JsonlLog(tmp_path / "log.jsonl").read() == []  # a fresh run starts over
    log.append({"step": 1, "loss": 0.5})
    assert log.read() == [{"step": 1, "loss": 0.5}]


def test_psnr_of_image_batches():
    images = torch.rand(2, 3, 8, 8)
    assert float(metrics.psnr(images, images).min()) >= 99.0
    assert torch.allclose(metrics.psnr(images, (images + 0.1).clamp(0, 1)), metrics.psnr(images, images + 0.1))
    with pytest.raises(ValueError, match="expected two batches of one shape"):
        metrics.psnr(images, images[:1])


def test_micro_dataset_has_every_sample_kind(micro_dataset, micro_dataset_config):
    from smoke_video.sim.dataset_reader import SmokeDataset

    counts = {
        (k, s): len(SmokeDataset(micro_dataset, k, s)) for k in ("sketch_to_psi", "video") for s in ("train", "val")
    }
    assert counts == {
        ("sketch_to_psi", "train"): 48,
        ("sketch_to_psi", "val"): 12,
        ("video", "train"): 8,
        ("video", "val"): 2,
    }
    sample = SmokeDataset(micro_dataset, "video", "train")[0]
    assert sample["video"].shape == (micro_dataset_config.sample_frames, 3, 32, 32) and sample["prompt"]


def test_validation_goes_to_the_log_the_images_and_the_trackers(tmp_path):
    from accelerate import Accelerator
    from accelerate.tracking import GeneralTracker

    from smoke_video.train.validation import record_validation, start_trackers

    class ListTracker(GeneralTracker):
        name, requires_logging_directory = "list", False

        def __init__(self):
            super().__init__()
            self.config, self.logged = None, []

        @property
        def tracker(self):
            return self

        def store_init_configuration(self, values):
            self.config = values

        def log(self, values, step=None, **kwargs):
            self.logged.append((step, values))

    tracker = ListTracker()
    acc = Accelerator(cpu=True, log_with=[tracker])
    args = argparse.Namespace(report_to="list", learning_rate=0.1, lr_warmup_steps=None, data="d")
    start_trackers(acc, args, "test")
    assert tracker.config == {"report_to": "list", "learning_rate": 0.1, "data": "d"}  # None dropped
    log = JsonlLog(tmp_path / "validation.jsonl")
    record = record_validation(acc, log, tmp_path, 7, {"psnr": 20.5, "prompts": ["a"]}, {"x": torch.rand(3, 4, 4)})
    assert log.read() == [record] and record["step"] == 7 and (tmp_path / record["images"] / "x.png").is_file()
    assert tracker.logged == [(7, {"val/psnr": 20.5})]
