"""What a training run logs: hyperparameters once, scalars, and the previews as videos beside the GIFs,
through each TorchRL logger (CSV always; TensorBoard, W&B and MLflow where importable, offline)."""

from __future__ import annotations

import importlib.util
import sys

import pytest
import torch

from evf_rl.config import preset
from evf_rl.evaluation.plots import preview_gif
from evf_rl.training import CHECKPOINT_NAME, train
from evf_rl.training.run_log import LOGGERS, check_logger, flat_hparams, make_logger


def _importable(*modules: str) -> bool:
    try:
        return all(importlib.util.find_spec(m) is not None for m in modules)
    except ModuleNotFoundError:
        return False


def _config(logger: str = "csv", steps: int = 4, gif_every: int = 2):
    cfg = preset("debug", model="evf")
    cfg.optim.steps = steps
    cfg.log.checkpoint_every = cfg.log.log_every = 2
    cfg.log.gif_every = gif_every
    cfg.log.logger = logger
    return cfg


def test_flat_hparams_by_hand():
    nested = {"optim": {"lr": 1e-3, "lr_milestones": (4000,), "grad_clip": None}, "seed": 3,
              "log": {"logger": "csv"}, "data": {"pair_twins": False}}
    assert flat_hparams(nested) == {"optim.lr": 1e-3, "optim.lr_milestones": "(4000,)", "optim.grad_clip": "None",
                                    "seed": 3, "log.logger": "csv", "data.pair_twins": False}


def test_csv_logger_writes_hparams_scalars_and_preview_videos(tiny_dataset, tmp_path):
    """TorchRL 0.15's CSVLogger: texts/hparams0.txt (sorted "key: value" lines), scalars/train/<name>.csv and
    videos/preview_<step>.pt, a uint8 [clips, T-1, 3, H, 2W] tensor (truth | prediction); the GIFs stay."""
    cfg = _config()
    run = tmp_path / "run"
    train(cfg, data=tiny_dataset, out=run, progress=False, preview_writer=preview_gif)
    logs = run / "logs"
    hparams = (logs / "texts" / "hparams0.txt").read_text().splitlines()
    expected = flat_hparams(cfg.to_dict())
    assert hparams == [f"{k}: {v}" for k, v in sorted(expected.items())]
    assert "optim.lr: 0.001" in hparams and "model.kind: evf" in hparams
    assert [ln.split(",")[0] for ln in (logs / "scalars" / "train" / "loss.csv").read_text().splitlines()] == ["2", "4"]
    v2, v4 = (torch.load(logs / "videos" / f"preview_{s}.pt") for s in (2, 4))
    clips, frames, size = cfg.log.gif_clips, cfg.data.clip_length - 1, cfg.model.image_size
    assert v4.dtype == torch.uint8 and v4.shape == (clips, frames, 3, size, 2 * size)
    assert torch.equal(v2[..., :size], v4[..., :size])  # the same held-out clips' ground truth
    assert not torch.equal(v4[..., :size], v4[..., size:])  # beside the model's prediction
    assert sorted(p.name for p in (run / "previews").iterdir()) == ["step_0000002.gif", "step_0000004.gif"]
    # a resumed run sends its config again (over the same file) and re-logs its previews
    train(_config(steps=6), data=tiny_dataset, out=run, resume=True, progress=False, preview_writer=preview_gif)
    assert sorted(p.name for p in (logs / "texts").iterdir()) == ["hparams0.txt"]
    assert "optim.steps: 6" in (logs / "texts" / "hparams0.txt").read_text().splitlines()
    assert (logs / "videos" / "preview_6.pt").is_file()


def test_unknown_logger_and_missing_packages_fail_early_naming_the_extra(tiny_dataset, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="logger: expected one of 'csv', 'tensorboard', 'wandb', 'mlflow', got 'neptune'"):
        check_logger("neptune")
    assert LOGGERS == ("csv", "tensorboard", "wandb", "mlflow")
    for module in ("tensorboard", "wandb", "moviepy", "mlflow", "omegaconf"):
        monkeypatch.setitem(sys.modules, module, None)  # as if not installed
    with pytest.raises(ImportError, match=r"logger='wandb' needs wandb and moviepy: pip install 'evf-rl\[wandb\]'"):
        check_logger("wandb", videos=True)
    with pytest.raises(ImportError, match=r"needs mlflow and omegaconf: pip install 'evf-rl\[mlflow\]'"):
        make_logger("mlflow", tmp_path / "m")
    check_logger("csv", videos=True)  # needs nothing beyond torchrl
    cfg = _config("tensorboard")
    with pytest.raises(ImportError, match=r"needs tensorboard.*pip install 'evf-rl\[tensorboard\]'"):
        train(cfg, data=tiny_dataset, out=tmp_path / "tb", progress=False, preview_writer=preview_gif)
    assert not (tmp_path / "tb" / CHECKPOINT_NAME).exists() and not (tmp_path / "tb" / "config.json").exists()


@pytest.mark.skipif(not _importable("tensorboard", "moviepy.editor"), reason="tensorboard extra not installed")
def test_tensorboard_logger_writes_events(tiny_dataset, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(_config("tensorboard", steps=2), data=tiny_dataset, out=tmp_path / "run", progress=False,
          preview_writer=preview_gif)
    [events] = (tmp_path / "run" / "logs").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    assert "train/loss" in acc.Tags()["scalars"] and "preview" in acc.Tags()["images"]
    assert any((tmp_path / "run" / "logs").rglob("*/events.out.tfevents.*"))  # add_hparams' own sub-run


@pytest.mark.skipif(not _importable("wandb", "moviepy"), reason="wandb extra not installed")
def test_wandb_logger_offline(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    train(_config("wandb", steps=2), data=tiny_dataset, out=tmp_path / "run", progress=False,
          preview_writer=preview_gif)
    [offline] = (tmp_path / "run" / "wandb").glob("offline-run-*")
    record = next(offline.glob("run-*.wandb")).read_bytes()
    assert b"optim.lr" in record and b"train/loss" in record
    assert any((offline / "files" / "media" / "videos").glob("preview_*.mp4"))


@pytest.mark.skipif(not _importable("mlflow", "omegaconf"), reason="mlflow extra not installed")
def test_mlflow_logger_file_store(tiny_dataset, tmp_path, monkeypatch):
    # restored afterwards: mlflow.set_tracking_uri sets the first, make_logger the second (when unset)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "")
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")
    videos = _importable("torchcodec")
    for run in ("a", "b"):  # the second run starts its own MLflow run (the first one was ended), in its own store
        train(_config("mlflow", steps=2), data=tiny_dataset, out=tmp_path / run, progress=False,
              preview_writer=preview_gif if videos else None)
    [params] = (tmp_path / "a" / "mlruns").glob("*/*/params")
    assert len(list((tmp_path / "b" / "mlruns").glob("*/*/params"))) == 1
    assert (params / "optim.lr").read_text() == "0.001" and (params / "model.kind").read_text() == "evf"
    assert (params.parent / "metrics" / "train" / "loss").is_file()
    assert "status: 3" in (params.parent / "meta.yaml").read_text()  # FINISHED
    if videos:
        assert any((params.parent / "artifacts" / "videos").glob("preview_step_*.mp4"))
