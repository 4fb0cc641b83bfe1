"""What a training run writes besides its checkpoint: the TorchRL logger's scalars (truncated on
resume) and the periodic preview GIFs."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from evf_rl.utils.io import atomic_write_text
from evf_rl.config import TrainConfig
from evf_rl.data import EpisodicDataset

log = logging.getLogger(__name__)


def _make_logger(kind: str, log_dir: Path):
    if kind == "tensorboard":
        try:
            from torchrl.record.loggers import TensorboardLogger

            return TensorboardLogger(exp_name="logs", log_dir=str(log_dir))
        except ImportError as err:
            raise ImportError(
                "logger='tensorboard' needs tensorboard: pip install 'evf-rl[tensorboard]'"
            ) from err
    if kind != "csv":
        raise ValueError(f"unknown logger {kind!r}; choose 'csv' or 'tensorboard'")
    from torchrl.record.loggers import CSVLogger

    return CSVLogger(exp_name="logs", log_dir=str(log_dir))


def _truncate_csv_logs(scalars_dir: Path, after_step: int) -> None:
    """On resume, drop rows logged after the checkpoint (they will be logged again)."""
    if not scalars_dir.is_dir():
        return
    for csv in scalars_dir.rglob("*.csv"):
        lines = csv.read_text().splitlines()
        kept = [ln for ln in lines if ln and int(ln.split(",", 1)[0]) <= after_step]
        if len(kept) != len(lines):
            atomic_write_text(csv, "".join(ln + "\n" for ln in kept))


def _scalar_metrics(loss_td: TensorDictBase) -> dict[str, float]:
    return {k: float(v) for k, v in loss_td.items() if v.numel() == 1}


class _Preview:
    """Periodic GIF of prior (imagined) predictions vs ground truth on held-out objects.

    Uses its own torch generator and a fixed batch so that writing previews never perturbs training.
    """

    def __init__(self, config: TrainConfig, data: str | Path, out: Path, device: torch.device,
                 writer: Callable[[dict[str, torch.Tensor], Path], Any]):

        self.writer = writer
        dc = config.data

        def dataset(split: str):
            return EpisodicDataset(
                data, split=split, clip_length=dc.clip_length, support_size=dc.support_size,
                support_length=dc.support_length, with_actions=dc.support_actions, seed=config.seed,
                support_exclude=dc.support_exclude,
                image_size=config.model.image_size,
            )

        try:
            ds = dataset(dc.eval_split)
        except ValueError:
            log.warning("no %r objects in %s: previews use the training split", dc.eval_split, data)
            ds = dataset(dc.train_split)
        # one clip from each of several objects (the sampler's objects_per_batch is 1 by default)
        ds.objects_per_batch = min(config.log.gif_clips, ds.num_objects)
        self.batch = ds.sample(config.log.gif_clips, generator=np.random.default_rng([config.seed, 10**6])).to(device)
        self.seed = config.seed
        self.dir = out / "previews"

    @torch.no_grad()
    def write(self, model: torch.nn.Module, step: int) -> Path:
        was_training = model.training
        model.eval()
        gen = torch.Generator(device=self.batch.device).manual_seed(self.seed)
        td = model.imagine(self.batch.clone(), generator=gen)
        model.train(was_training)
        truth = self.batch["query", "pixels"][:, 1:]  # predictions are of frames 1..T-1
        pred = td["query", "pred_pixels"].clamp(0, 1)
        path = self.dir / f"step_{step:07d}.gif"
        self.writer({"ground truth": truth.cpu(), "prediction (prior)": pred.cpu()}, path)
        return path
