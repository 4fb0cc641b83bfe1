"""What a training run writes besides its checkpoint: the TorchRL logger's scalars (truncated on
resume), the run's hyperparameters, and the periodic previews (GIF files, also sent to the logger as
videos).

Loggers (``LogConfig.logger``, ``evf-rl train --logger``), all TorchRL's:

- ``"csv"`` (default, no extra package): ``RUN/logs/scalars/<name>.csv``, ``RUN/logs/texts/hparams0.txt``
  and ``RUN/logs/videos/preview_<step>.pt`` (the video tensor, ``torch.save``).
- ``"tensorboard"``: event files in ``RUN/logs`` (``pip install 'evf-rl[tensorboard]'``).
- ``"wandb"``: a W&B run saved under ``RUN/wandb``, named after the run directory; project, entity and
  ``WANDB_MODE=offline`` come from W&B's own environment variables (``pip install 'evf-rl[wandb]'``).
- ``"mlflow"``: an experiment named after the run directory in the file store ``RUN/mlruns``
  (``mlflow ui --backend-store-uri RUN/mlruns``; ``pip install 'evf-rl[mlflow]'``).

A resumed run drops the CSV rows logged after its checkpoint (they are logged again); W&B and MLflow
record a resumed run as a new run.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import CSVLogger, Logger, get_logger

from evf_rl.config import TrainConfig
from evf_rl.data import EpisodicDataset
from evf_rl.utils.io import atomic_write_text

__all__ = ["LOGGERS", "PREVIEW_VIDEO", "Preview", "check_logger", "close_logger", "flat_hparams", "make_logger",
           "run_logger", "scalar_metrics", "truncate_csv_logs"]

log = logging.getLogger(__name__)

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
"""The logger backends :func:`make_logger` builds."""

PREVIEW_VIDEO = "preview"
"""The name the previews are logged under (``log_video``); the CSV logger writes ``videos/preview_<step>.pt``."""

# the modules each backend imports (the extra of the same name installs them), and those its log_video needs:
# TensorBoard's add_video encodes through moviepy.editor (moviepy < 2), W&B's Video through moviepy, and
# TorchRL's MLflow logger through torchcodec; its log_hparams imports omegaconf.
_MODULES = {"csv": (), "tensorboard": ("tensorboard",), "wandb": ("wandb",), "mlflow": ("mlflow", "omegaconf")}
_VIDEO_MODULES = {"csv": (), "tensorboard": ("moviepy.editor",), "wandb": ("moviepy",), "mlflow": ("torchcodec",)}


def _importable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # the parent of a dotted name is missing
        return False


def check_logger(kind: str, *, videos: bool = False) -> None:
    """Fails early if :func:`make_logger` cannot build ``kind`` here.

    Args:
        kind: one of :data:`LOGGERS`.
        videos: the run will log preview videos (their encoder must be installed too).

    Raises:
        ValueError: ``kind`` is not one of :data:`LOGGERS`.
        ImportError: naming the missing package(s) and the extra that installs them.
    """
    if kind not in LOGGERS:
        raise ValueError(f"logger: expected one of {', '.join(map(repr, LOGGERS))}, got {kind!r}")
    needed = _MODULES[kind] + (_VIDEO_MODULES[kind] if videos else ())
    missing = [m.split(".")[0] for m in needed if not _importable(m)]
    if missing:
        raise ImportError(f"logger={kind!r} needs {' and '.join(missing)}"
                          f"{' (for the preview videos)' if set(missing) <= {'moviepy', 'torchcodec'} else ''}: "
                          f"pip install 'evf-rl[{kind}]'")


def make_logger(kind: str, run_dir: str | Path, *, videos: bool = False) -> Logger:
    """The run's TorchRL logger (see the module docstring for where each writes).

    ``"csv"`` is built as ``CSVLogger(video_format="pt")`` rather than through ``get_logger``, whose
    CSV logger writes MP4 videos and so needs torchcodec; the other backends come from
    :func:`torchrl.record.loggers.get_logger`.

    Args:
        kind: one of :data:`LOGGERS`.
        run_dir: the run directory.
        videos: the run logs preview videos (their encoder must be installed too).

    Returns:
        A :class:`torchrl.record.loggers.Logger`; end it with :func:`close_logger`.

    Raises:
        ValueError, ImportError: as :func:`check_logger`.
    """
    check_logger(kind, videos=videos)
    run_dir = Path(run_dir)
    if kind == "csv":
        return CSVLogger(exp_name="logs", log_dir=str(run_dir), video_format="pt")
    if kind == "tensorboard":
        return get_logger("tensorboard", logger_name=str(run_dir), experiment_name="logs")
    if kind == "wandb":
        return get_logger("wandb", logger_name=str(run_dir), experiment_name=run_dir.name)
    # the store get_logger builds; recent MLflow (3.18) refuses a file store unless this is set
    os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    return get_logger("mlflow", logger_name=str(run_dir / "mlruns"), experiment_name=run_dir.name)


def close_logger(logger: Logger) -> None:
    """Flushes and ends the logger's run (W&B's ``finish``, TensorBoard's ``close``; MLflow's active run is
    ended too, which TorchRL's ``shutdown`` leaves open), so that a later run in the same process starts
    its own."""
    logger.shutdown()
    if type(logger).__name__ == "MLFlowLogger":
        import mlflow

        mlflow.end_run()


@contextlib.contextmanager
def run_logger(kind: str, run_dir: str | Path, *, hparams: Mapping[str, Any], videos: bool = False
               ) -> Iterator[Logger]:
    """:func:`make_logger`, which is sent ``hparams`` once (``log_hparams``) and closed on leaving
    (:func:`close_logger`), also when training fails.

    Args:
        kind, run_dir, videos: as :func:`make_logger`.
        hparams: a flat dict (:func:`flat_hparams`).
    """
    logger = make_logger(kind, run_dir, videos=videos)
    try:
        logger.log_hparams(dict(hparams))
        yield logger
    finally:
        close_logger(logger)


def flat_hparams(config: Mapping[str, Any], *, prefix: str = "") -> dict[str, int | float | str | bool]:
    """A nested config dict as one flat dict for ``Logger.log_hparams``: ``{"optim.lr": 0.001, ...}``.

    Numbers, strings and booleans stay; anything else (None, tuples, lists) becomes its ``str``, the
    value types TensorBoard's and MLflow's hyperparameters take. Own code: TorchRL's ``log_hparams``
    passes a dict on as it is (it converts only OmegaConf configs, to nested containers).

    Examples:
        >>> flat_hparams({"optim": {"lr": 0.001, "lr_milestones": (4000,)}, "device": None})
        {'optim.lr': 0.001, 'optim.lr_milestones': '(4000,)', 'device': 'None'}
    """
    flat: dict[str, int | float | str | bool] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flat_hparams(value, prefix=f"{name}."))
        elif isinstance(value, (bool, int, float, str)):
            flat[name] = value
        else:
            flat[name] = str(value)
    return flat


def truncate_csv_logs(scalars_dir: Path, after_step: int) -> None:
    """On resume, drop the CSV rows (``step,value``) logged after the checkpoint's step: they will be
    logged again. Other files are left alone; a missing directory is no error.

    Own code: TorchRL's CSV logger appends to its files and its ``state_dict`` keeps counters, not
    which rows a checkpoint covers."""
    if not scalars_dir.is_dir():
        return
    for csv in scalars_dir.rglob("*.csv"):
        lines = csv.read_text().splitlines()
        kept = [ln for ln in lines if ln and int(ln.split(",", 1)[0]) <= after_step]
        if len(kept) != len(lines):
            atomic_write_text(csv, "".join(ln + "\n" for ln in kept))


def scalar_metrics(loss_td: TensorDictBase) -> dict[str, float]:
    """The one-element entries of a loss TensorDict as floats (what the logger records)."""
    return {k: float(v) for k, v in loss_td.items() if v.numel() == 1}


class Preview:
    """Periodic previews of prior (imagined) predictions vs ground truth on held-out objects.

    Uses its own torch generator and a fixed batch so that writing previews never perturbs training.

    Args:
        config: the run's config (``data`` and ``log.gif_clips``: one clip from each of that many objects).
        data: the dataset directory (its ``eval_split`` objects, else the training split's).
        out: the run directory; GIFs go to ``out/previews/step_XXXXXXX.gif``.
        device: where the batch lives.
        writer: ``writer(videos, path)`` drawing the GIF (e.g. :func:`evf_rl.evaluation.plots.preview_gif`).
        logger: also sent there, ``log_video(PREVIEW_VIDEO, uint8 [N, T-1, 3, H, 2W], step)``: ground truth
            left, prediction right (None: GIF only).
    """

    def __init__(self, config: TrainConfig, data: str | Path, out: Path, device: torch.device,
                 writer: Callable[[dict[str, torch.Tensor], Path], Any], *, logger: Logger | None = None) -> None:
        self.writer = writer
        self.logger = logger
        dc = config.data

        def dataset(split: str) -> EpisodicDataset:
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
        """Imagines the fixed batch with ``model`` (eval mode, restored after), writes the GIF and logs
        the video; returns the GIF's path."""
        was_training = model.training
        model.eval()
        gen = torch.Generator(device=self.batch.device).manual_seed(self.seed)
        td = model.imagine(self.batch.clone(), generator=gen)
        model.train(was_training)
        truth = self.batch["query", "pixels"][:, 1:]  # predictions are of frames 1..T-1
        pred = td["query", "pred_pixels"].clamp(0, 1)
        path = self.dir / f"step_{step:07d}.gif"
        self.writer({"ground truth": truth.cpu(), "prediction (prior)": pred.cpu()}, path)
        if self.logger is not None:
            video = torch.cat([_uint8(truth), _uint8(pred)], dim=-1).cpu()
            self.logger.log_video(PREVIEW_VIDEO, video, step=step, fps=4)
        return path


def _uint8(frames: torch.Tensor) -> torch.Tensor:
    """Frames as uint8: unchanged if they are, else float in [0, 1] scaled and rounded."""
    if frames.dtype == torch.uint8:
        return frames
    return frames.clamp(0, 1).mul(255).round().to(torch.uint8)
