"""The training loop: :func:`train` (see :mod:`evf_rl.training`)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from tqdm.auto import tqdm

from evf_rl.utils.io import atomic_write_text, directory_lock
from evf_rl.adaptation import MAMLUpdate
from evf_rl.checkpoints import (CHECKPOINT_NAME, EMA_RUN, LEGACY_PROPERTY_HEAD, NonFiniteLossError, load_checkpoint,
                                resolve_device, save_checkpoint, world_model_hparams)
from evf_rl.config import TrainConfig
from evf_rl.data import EpisodicDataset
from evf_rl.data.buffer import EpisodicSampler, EpisodicStorage
from evf_rl.modules import make_world_model
from evf_rl.objectives import MotionWeight, PropertyRegression, SetELBOLoss, TwinDifference
from evf_rl.training.averaging import WeightAverage
from evf_rl.training.run_log import Preview, check_logger, flat_hparams, run_logger, scalar_metrics, truncate_csv_logs
from evf_rl.training.update import ELBOUpdate

__all__ = ["TrainResult", "train"]

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    run_dir: Path
    steps: int
    """Optimisation steps completed in total (including those before a resume)."""
    wall_time_s: float
    """Wall time of this call (excluding previews and checkpoints is not attempted)."""
    sequences_per_s: float
    """Query clips processed per second in this call."""
    final_metrics: dict[str, float]
    """Mean of the logged scalars over the last logging window."""
    checkpoint: Path


def _distributed() -> tuple[int, int]:
    """``(world_size, rank)``: from torchrun's environment (``WORLD_SIZE``, ``RANK``), else ``(1, 0)``.

    Under torchrun the default process group is initialised here if it is not already: gloo on
    CPU, nccl on CUDA.
    """
    import os

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 1, 0
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_world_size(), dist.get_rank()


def _check_same_model(saved: dict[str, Any], model: torch.nn.Module, source: Path | str) -> None:
    """Refuse a checkpoint whose model (its hparams, with the defaults of later options) differs from the config's."""
    if world_model_hparams(saved) != dict(model.hparams):
        raise ValueError(f"{source}: checkpoint model {saved} differs from the config's {dict(model.hparams)}")


def _train(
    config: TrainConfig,
    *,
    data: str | Path,
    out: str | Path,
    resume: bool = False,
    steps: int | None = None,
    progress: bool | None = None,
    make_model: Callable[..., torch.nn.Module] | None = None,
    make_update: Callable[..., Callable[[TensorDictBase, int], TensorDictBase]] | None = None,
    init_from: str | Path | None = None,
    preview_writer: Callable[[dict[str, torch.Tensor], Path], Any] | None = None,
) -> TrainResult:
    """Train an EVF or SAVP world model with the set-level ELBO.

    Args:
        config: the resolved configuration (see :func:`evf_rl.config.preset`).
        data: dataset directory written by ``evf-rl generate``.
        out: run directory (created); holds the checkpoint, logs and preview GIFs.
        resume: continue from ``out/checkpoint.pt`` (exactly: same batches, same RNG).
        steps: total number of steps, overriding ``config.optim.steps``.
        progress: show a tqdm bar (None: only on a TTY).
        make_model: factory replacing :func:`evf_rl.modules.make_world_model` (tests inject fakes).
        make_update: ``make_update(loss_fn, optimizer, grad_clip=...)`` building the per-step update
            (default :class:`ELBOUpdate`; :class:`evf_rl.adaptation.MAMLUpdate` meta-trains).
            When None and ``config.meta.algorithm`` is ``"maml"``/``"fomaml"``, MAML is used.
        init_from: a run directory or checkpoint whose model weights initialise this run (same
            architecture); ignored when resuming.
        preview_writer: ``writer(videos, path)`` called every ``config.log.gif_every`` steps with
            ``{"ground truth": [N, T, 3, H, W] uint8, "prediction (prior)": [N, T, 3, H, W] float in
            [0, 1]}`` (CPU) and ``out/previews/step_XXXXXXX.gif``, e.g.
            :func:`evf_rl.evaluation.plots.preview_gif` (what the CLI passes); the same frames also go
            to the logger as one video (:class:`~evf_rl.training.run_log.Preview`). None: no previews
            (training sits below evaluation and does not draw by itself).

    Returns:
        A :class:`TrainResult`.

    Raises:
        NonFiniteLossError: a loss became NaN/inf (the last checkpoint stays intact).
        FileExistsError: ``out`` already holds a checkpoint and ``resume`` is False.
        ImportError: ``config.log.logger``'s package is not installed (the message names its extra).

    Examples:
        >>> from evf_rl.config import preset
        >>> result = train(preset("debug"), data="data/demo", out="runs/evf-debug")  # doctest: +SKIP
    """

    out = Path(out)
    ckpt_path = out / CHECKPOINT_NAME
    config.optim = dataclasses.replace(config.optim)  # re-checks fields set after construction (the schedule)
    world_size, rank = _distributed()
    lead = rank == 0  # only rank 0 writes checkpoints, logs, previews and summaries
    total_steps = _check_run(config, ckpt_path, resume=resume, steps=steps, world_size=world_size)
    out.mkdir(parents=True, exist_ok=True)
    previews = config.log.gif_every > 0 and lead and preview_writer is not None
    check_logger(config.log.logger, videos=previews)  # a missing package fails before any work
    device = _device(config, world_size, rank)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    dataset = _dataset(config, data)
    torch.manual_seed(config.seed)
    model, loss_fn, optimizer = _build(config, dataset, data, make_model, device)
    start_step, elapsed_before, restored_metrics, restored_average = _restore(
        model, loss_fn, optimizer, ckpt_path, resume=resume, init_from=init_from, device=device, lead=lead)
    if lead:
        atomic_write_text(out / "config.json", json.dumps(config.to_dict(), indent=2))
    update = _make_update(config, loss_fn, optimizer, make_update, world_size=world_size, rank=rank)
    average = _weight_average(config, model, restored_average)
    # the config goes to the logger once per call (a resume sends its own); the logger is closed after the loop
    with (run_logger(config.log.logger, out, hparams=flat_hparams(config.to_dict()), videos=previews) if lead
          else contextlib.nullcontext()) as logger:
        preview = Preview(config, data, out, device, preview_writer, logger=logger) if previews else None
        model.train()
        t0 = time.perf_counter()
        final, seen_sequences = _loop(
            config, model, loss_fn, optimizer, update, dataset, average, device=device, ckpt_path=ckpt_path,
            start_step=start_step, total_steps=total_steps, restored_metrics=restored_metrics, logger=logger,
            preview=preview, lead=lead, progress=progress, elapsed=lambda: elapsed_before + time.perf_counter() - t0)
        wall = time.perf_counter() - t0
    if lead and total_steps == start_step and not ckpt_path.exists():
        _save(ckpt_path, model, optimizer, average, step=start_step, config=config, loss=loss_state(loss_fn))
    if world_size > 1:
        import torch.distributed as dist

        dist.barrier()  # every rank returns after rank 0's last checkpoint is on disk
    result = TrainResult(
        run_dir=out,
        steps=max(total_steps, start_step),
        wall_time_s=wall,
        sequences_per_s=seen_sequences / wall if wall > 0 else 0.0,
        final_metrics=final,
        checkpoint=ckpt_path,
    )
    if lead:
        summary = _summary(config, model, result, elapsed_total=elapsed_before + wall, init_from=init_from,
                           world_size=world_size)
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return result


def _check_run(config: TrainConfig, ckpt_path: Path, *, resume: bool, steps: int | None, world_size: int) -> int:
    """Checks the run's settings against the run directory; returns the total number of steps."""
    if world_size > 1 and config.meta.algorithm != "none":
        raise ValueError(f"meta-training ({config.meta.algorithm}) does not run under torchrun; "
                         "run SAVP-MAML in one process")
    if config.meta.algorithm not in ("none", "maml", "fomaml"):
        raise ValueError(f"unknown meta algorithm {config.meta.algorithm!r}; choose 'none', 'maml' or 'fomaml'")
    total_steps = int(steps if steps is not None else config.optim.steps)
    if total_steps < 0:
        raise ValueError(f"steps must be >= 0, got {total_steps}")
    if ckpt_path.exists() and not resume:
        raise FileExistsError(f"{ckpt_path} exists: pass resume=True (--resume) or choose another --out")
    return total_steps


def _device(config: TrainConfig, world_size: int, rank: int) -> torch.device:
    device = resolve_device(config.device)
    if world_size > 1 and device.type == "cuda":
        import os

        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)) % torch.cuda.device_count())
    return device


def _dataset(config: TrainConfig, data: str | Path) -> EpisodicDataset:
    dc = config.data
    return EpisodicDataset(
        data,
        split=dc.train_split,
        clip_length=dc.clip_length,
        support_size=dc.support_size,
        support_length=dc.support_length,
        # MAML adapts on the support clips as training clips, so it needs their actions
        with_actions=dc.support_actions or config.meta.algorithm != "none",
        objects_per_batch=dc.objects_per_batch,
        pair_twins=dc.pair_twins,
        support_exclude=dc.support_exclude,
        seed=config.seed,
        image_size=config.model.image_size,  # frames are area-downsampled when the model is smaller
    )


def _build(config: TrainConfig, dataset: EpisodicDataset, data: str | Path,
           make_model: Callable[..., torch.nn.Module] | None, device: torch.device):
    """The model (from the config and the dataset's action and property sizes), its loss with the
    configured terms, and Adam over both (a term such as the teacher head has parameters of its own)."""
    factory = make_model or make_world_model
    model_kwargs = config.model.world_model_kwargs(action_dim=dataset.action_dim, properties_dim=dataset.properties_dim)
    model = factory(**model_kwargs).to(device)
    lc = config.loss
    loss_fn = SetELBOLoss(
        model, beta=lc.beta, gamma=lc.gamma, beta_warmup_steps=lc.beta_warmup_steps,
        beta_warmup_start=lc.beta_warmup_start, free_nats=lc.free_nats,
        pixel_weight=MotionWeight(lc.motion_weight) if lc.motion_weight > 0 else None,
        terms=_terms(config, model, dataset, data)).to(device)
    return model, loss_fn, torch.optim.Adam(loss_fn.parameters(), lr=config.optim.lr)


def _terms(config: TrainConfig, model: torch.nn.Module, dataset: EpisodicDataset, data: str | Path) -> list:
    """The set-ELBO's optional terms that the ``loss`` section asks for (each off at weight 0)."""
    lc, terms = config.loss, []
    if lc.twin_weight > 0:
        terms.append(TwinDifference(lc.twin_weight))
    if lc.property_weight > 0:  # the teacher head regresses the dataset's hidden properties
        if dataset.properties_dim < 1:
            raise ValueError(f"property_weight > 0: the dataset {data} records no hidden properties")
        if not getattr(model, "context_is_inferred", False):
            raise ValueError(f"property_weight > 0: the teacher head reads E(c|S); a {config.model.kind} model has none")
        terms.append(PropertyRegression(model.context_dim, dataset.properties_dim, weight=lc.property_weight,
                                        frame=config.model.oracle_frame))
    return terms


def loss_state(loss_fn: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The loss module's own state, without the world model's (its step counter, the terms' parameters)."""
    return {k: v for k, v in loss_fn.state_dict().items() if not k.startswith("world_model.")}


def _load_loss_state(loss_fn: torch.nn.Module, saved: dict[str, torch.Tensor] | None, source: Path | str) -> None:
    """Restore :func:`loss_state` (a 0.1 checkpoint's teacher head goes into its PropertyRegression term)."""
    saved = dict(saved or {})
    legacy = {k[len(LEGACY_PROPERTY_HEAD) + 1:]: saved.pop(k) for k in list(saved) if k.startswith(LEGACY_PROPERTY_HEAD)}
    heads = [i for i, t in enumerate(getattr(loss_fn, "terms", [])) if isinstance(t, PropertyRegression)]
    if legacy and heads:
        saved.update({f"terms.{heads[0]}.head.{k}": v for k, v in legacy.items()})
    mine = loss_state(loss_fn)
    unexpected = sorted(set(saved) - set(mine))
    if unexpected:
        raise ValueError(f"{source}: the checkpoint's loss state {unexpected} does not fit this run's loss terms")
    loss_fn.load_state_dict({**loss_fn.state_dict(), **saved})


def _restore(model: torch.nn.Module, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer, ckpt_path: Path, *,
             resume: bool,
             init_from: str | Path | None, device: torch.device, lead: bool
             ) -> tuple[int, float, dict[str, float], dict[str, Any] | None]:
    """Resumes from ``ckpt_path`` (weights, Adam, RNG) or initialises from ``init_from``; returns
    ``(start step, seconds trained before, the checkpoint's metrics, its weight average's state or None)``."""
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, map_location=device)
        _check_same_model(state["model_hparams"], model, ckpt_path)
        if state["optimizer"] is None:
            raise ValueError(f"{ckpt_path}: holds no optimiser state (a weight average's run, RUN/{EMA_RUN}?); "
                             "train on from it with --init-from instead of --resume")
        model.load_state_dict(state["model"])
        _load_loss_state(loss_fn, state.get("loss"), ckpt_path)
        optimizer.load_state_dict(state["optimizer"])  # its saved rate: the loop sets the config's schedule
        torch.set_rng_state(state["torch_rng"])
        if torch.cuda.is_available() and state["cuda_rng"]:
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        if lead:
            truncate_csv_logs(ckpt_path.parent / "logs", state["step"])
        log.info("resumed %s at step %d", ckpt_path, state["step"])
        return state["step"], state["elapsed_s"], dict(state.get("metrics", {})), state.get("ema")
    if init_from is not None:
        source = load_checkpoint(init_from, map_location=device)
        _check_same_model(source["model_hparams"], model, init_from)
        model.load_state_dict(source["model"])
        log.info("initialised from %s (step %d)", init_from, source["step"])
    return 0, 0.0, {}, None


def _weight_average(config: TrainConfig, model: torch.nn.Module,
                    restored: dict[str, Any] | None) -> WeightAverage | None:
    """The run's weight average (``config.optim.ema_decay > 0``): ``restored``, the state a resumed
    checkpoint kept, else started from the model's current weights (its initialisation, or the resumed
    weights of a run that kept none)."""
    if config.optim.ema_decay <= 0:
        return None
    average = WeightAverage(model, decay=config.optim.ema_decay)
    if restored is not None:
        average.load_checkpoint_state(restored)
    return average


def _save(ckpt_path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
          average: WeightAverage | None, *, step: int, config: TrainConfig, elapsed_s: float = 0.0,
          metrics: dict[str, float] | None = None, loss: dict[str, torch.Tensor] | None = None) -> None:
    """The checkpoint; with a weight average, also ``RUN/ema/checkpoint.pt``, a run of the averaged weights."""
    save_checkpoint(ckpt_path, model=model, optimizer=optimizer, step=step, config=config, elapsed_s=elapsed_s,
                    metrics=metrics, ema=None if average is None else average.checkpoint_state(), loss=loss)
    if average is not None:
        (ckpt_path.parent / EMA_RUN).mkdir(exist_ok=True)
        save_checkpoint(ckpt_path.parent / EMA_RUN / CHECKPOINT_NAME, model=average.module, optimizer=None,
                        step=step, config=config, elapsed_s=elapsed_s, metrics=metrics)


def _make_update(config: TrainConfig, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer,
                 make_update: Callable[..., Callable[[TensorDictBase, int], TensorDictBase]] | None, *,
                 world_size: int, rank: int) -> Callable[[TensorDictBase, int], TensorDictBase]:
    """The per-step update: :class:`ELBOUpdate`, MAML when meta-training, or the caller's."""
    meta = config.meta.algorithm
    if meta != "none" and make_update is None:
        make_update = functools.partial(
            MAMLUpdate, inner_steps=config.meta.inner_steps, inner_lr=config.meta.inner_lr,
            first_order=(meta == "fomaml"),
        )
    if make_update is None:
        if config.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision: expected 'fp32' or 'bf16', got {config.precision!r}")
        return ELBOUpdate(loss_fn, optimizer, grad_clip=config.optim.grad_clip,
                          micro_batches=config.optim.grad_accumulation, world_size=world_size, rank=rank,
                          seed=config.seed, autocast_dtype=torch.bfloat16 if config.precision == "bf16" else None,
                          compile=config.compile)
    if config.compile:
        raise ValueError("compile: only the default ELBO update compiles (not MAML or a given update)")
    if config.optim.grad_accumulation != 1:
        raise ValueError("grad_accumulation > 1 needs the default ELBO update (not MAML)")
    return make_update(loss_fn, optimizer, grad_clip=config.optim.grad_clip)


def _loop(config: TrainConfig, model, loss_fn, optimizer, update, dataset: EpisodicDataset,
          average: WeightAverage | None, *, device: torch.device,
          ckpt_path: Path, start_step: int, total_steps: int, restored_metrics: dict[str, float], logger, preview,
          lead: bool, progress: bool | None, elapsed: Callable[[], float]) -> tuple[dict[str, float], int]:
    """Steps ``start_step .. total_steps``: sample, update, log, checkpoint, preview. Returns the last
    logging window's mean metrics and the number of query clips seen."""
    dc = config.data
    window: dict[str, list[float]] = {}
    final: dict[str, float] = restored_metrics
    seen_sequences = 0
    bar = tqdm(range(start_step, total_steps), initial=start_step, total=total_steps,
               disable=(None if progress is None else not progress) if lead else True,
               desc=f"train {config.model.kind}",
               dynamic_ncols=True)
    # the shards as a TorchRL replay buffer: batch `step` is drawn with default_rng([seed, step])
    buffer = TensorDictReplayBuffer(
        storage=EpisodicStorage(dataset), sampler=EpisodicSampler(config.seed, start=start_step),
        collate_fn=EpisodicStorage.collate, batch_size=dc.batch_size,
    )
    for step in bar:
        lr = config.optim.lr_at(step)  # the config's schedule, which may also lower a resumed run's rate
        for group in optimizer.param_groups:
            if group["lr"] != lr:
                log.info("learning rate %g -> %g from step %d", group["lr"], lr, step)
                group["lr"] = lr
        batch = buffer.sample().exclude("index")
        # pinned host memory and a non-blocking copy on CUDA (the next sample overlaps the transfer)
        batch = batch.pin_memory().to(device, non_blocking=True) if device.type == "cuda" else batch.to(device)
        try:
            loss_td = update(batch, step)
        except NonFiniteLossError as err:
            raise NonFiniteLossError(f"{err}; the last good checkpoint is {ckpt_path} "
                                     "(lower the learning rate or enable grad clipping, then resume)") from None
        if average is not None:
            average.update_parameters(model)
        seen_sequences += dc.batch_size
        for k, v in scalar_metrics(loss_td).items():
            window.setdefault(k, []).append(v)
        done = step + 1
        if done % config.log.log_every == 0 or done == total_steps:
            final = {k: float(np.mean(v)) for k, v in window.items()}
            if logger is not None:
                logger.log_metrics({**{f"train/{k}": v for k, v in final.items()}, "train/lr": lr}, step=done)
            window = {}
            bar.set_postfix(loss=f"{final['loss']:.4f}", psnr=f"{final.get('psnr', math.nan):.2f}")
        if lead and (done % config.log.checkpoint_every == 0 or done == total_steps):
            _save(ckpt_path, model, optimizer, average, step=done, config=config, elapsed_s=elapsed(), metrics=final,
                  loss=loss_state(loss_fn))
        if preview is not None and (done % config.log.gif_every == 0 or done == total_steps):
            preview.write(model, done)
    bar.close()
    if not final and window:
        final = {k: float(np.mean(v)) for k, v in window.items()}
    return final, seen_sequences


def _summary(config: TrainConfig, model: torch.nn.Module, result: TrainResult, *, elapsed_total: float,
             init_from: str | Path | None, world_size: int) -> dict[str, Any]:
    return {
        "steps": result.steps,
        "wall_time_s": elapsed_total,
        # over the whole run (all calls), so a run finished by a resume reports its real speed
        "sequences_per_s": result.steps * config.data.batch_size / elapsed_total if elapsed_total > 0 else 0.0,
        "final_metrics": result.final_metrics,
        "model": config.model.kind,
        "preset": config.preset,
        "parameters": sum(p.numel() for p in model.parameters()),
        "meta": config.meta.algorithm,
        "init_from": str(init_from) if init_from is not None else None,
        "world_size": world_size,
        "grad_accumulation": config.optim.grad_accumulation,
    }


def train(config: TrainConfig, *, data: str | Path, out: str | Path, **kwargs: Any) -> TrainResult:

    world_size, rank = _distributed()
    if rank != 0:  # under torchrun only rank 0 writes, so only rank 0 holds the lock
        return _train(config, data=data, out=out, **kwargs)
    with directory_lock(out, purpose="evf-rl train"):
        return _train(config, data=data, out=out, **kwargs)


train.__doc__ = (_train.__doc__ or "") + """
    While it writes, ``out/.lock`` holds this process's pid: a second process training into the same
    ``out`` refuses (``FileExistsError`` naming the holder); a lock left by a killed process is
    taken over, and that process's temporary files are removed.
    """
