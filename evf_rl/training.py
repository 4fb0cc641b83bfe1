"""The one training loop: EVF and SAVP, used by ``evf-rl train``, ``evf-rl demo`` and ``examples/``.

One step = sample an episodic batch (support + query of one object) → ``SetELBOLoss`` → Adam.
The loop owns the run directory::

    RUN/
      checkpoint.pt     atomic (temp file + os.replace): model, optimiser, step, RNG state, config
      config.json       the resolved TrainConfig
      logs/             TorchRL CSVLogger (or TensorboardLogger) scalars
      previews/         GIFs of imagined (prior) predictions vs ground truth on unseen objects
      summary.json      final metrics, wall time, throughput

Reliability:

- Resuming (``resume=True``) restores weights, Adam moments, the step and the torch RNG; batches are
  drawn with a generator seeded by ``(seed, step)``, so a resumed run ends with exactly the weights of an
  uninterrupted one.
- A non-finite loss stops training with :class:`NonFiniteLossError` *before* the optimiser step; the
  last checkpoint on disk is the last good state.
- Checkpoints load with ``torch.load(weights_only=True)``.

Reference: paper §Stochastic Lower Bound (the objective); the authors' released training settings.
"""

from __future__ import annotations

import functools
import inspect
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

from evf_rl._atomic import atomic_write_text, directory_lock
from evf_rl.adaptation import MAMLUpdate
from evf_rl.checkpoints import (  # re-exported: the checkpoint API predates its own module
    CHECKPOINT_NAME,
    NonFiniteLossError,
    load_checkpoint,
    load_world_model,
    resolve_device,
    save_checkpoint,
)
from evf_rl.config import TrainConfig
from evf_rl.data import EpisodicDataset
from evf_rl.data.buffer import EpisodicSampler, EpisodicStorage
from evf_rl.modules import make_world_model
from evf_rl.objectives import SetELBOLoss

__all__ = [
    "CHECKPOINT_NAME",
    "ELBOUpdate",
    "NonFiniteLossError",
    "TrainResult",
    "load_checkpoint",
    "load_world_model",
    "resolve_device",
    "save_checkpoint",
    "train",
]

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


# --------------------------------------------------------------------------------------------
# Logging helpers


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


# --------------------------------------------------------------------------------------------
# The loop


class ELBOUpdate:
    """One optimisation step of the set-level ELBO: loss → finite check → backward → clip → Adam.

    The training loop calls ``update(batch, step)``; other update rules (e.g.
    :class:`evf_rl.adaptation.MAMLUpdate`) implement the same call so they share the loop, its
    checkpoints, logs and resume logic.

    Args:
        loss_fn: a :class:`~evf_rl.objectives.SetELBOLoss` (anything with ``set_step`` and returning
            ``loss_*`` terms).
        optimizer: the optimiser over the model's parameters.
        grad_clip: global gradient-norm clip (None disables).

    Returns (of ``__call__``):
        The detached loss TensorDict plus ``"loss"``, the summed objective.

    Raises:
        NonFiniteLossError: before any parameter is touched.
    """

    def __init__(self, loss_fn: torch.nn.Module, optimizer: torch.optim.Optimizer, *,
                 grad_clip: float | None = None, micro_batches: int = 1, world_size: int = 1, rank: int = 0,
                 seed: int = 0, autocast_dtype: torch.dtype | None = None) -> None:
        if micro_batches < 1 or world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"ELBOUpdate: need micro_batches >= 1 and 0 <= rank < world_size, got "
                             f"{micro_batches}, rank {rank} of {world_size}")
        self.loss_fn = loss_fn
        self.optimizer = optimizer
        self.grad_clip = grad_clip
        self.params = [p for g in optimizer.param_groups for p in g["params"]]
        self.micro_batches, self.world_size, self.rank, self.seed = micro_batches, world_size, rank, seed
        self.autocast_dtype = autocast_dtype

    def _loss(self, batch: TensorDictBase) -> TensorDictBase:
        if self.autocast_dtype is None:
            return self.loss_fn(batch)
        device = batch.device if batch.device is not None else next(iter(self.params)).device
        with torch.autocast(device_type=torch.device(device).type, dtype=self.autocast_dtype):
            out = self.loss_fn(batch)
        return out.apply(lambda x: x.float() if x.is_floating_point() else x)

    def __call__(self, batch: TensorDictBase, step: int) -> TensorDictBase:
        self.loss_fn.set_step(step)
        if self.micro_batches == 1 and self.world_size == 1:  # the plain step (the global torch RNG stream)
            loss_td = self._loss(batch)
            total = self._checked_total(loss_td, step)
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            return self._step(loss_td, total)
        # the global batch in world_size x micro_batches equal chunks; this rank takes its own
        chunks = self.world_size * self.micro_batches
        B = batch.batch_size[0]
        if B % chunks:
            raise ValueError(f"batch_size {B} must be divisible by world_size x grad_accumulation = {chunks}")
        size = B // chunks
        self.optimizer.zero_grad(set_to_none=True)
        parts = []
        for j in range(self.micro_batches):
            c = self.rank * self.micro_batches + j
            torch.manual_seed(int(np.random.SeedSequence([self.seed, step, c]).generate_state(1)[0]))
            loss_td = self._loss(batch[c * size:(c + 1) * size])
            total = self._checked_total(loss_td, step)
            (total / self.micro_batches).backward()
            out = loss_td.detach()
            out["loss"] = total.detach()
            parts.append(out)
        mean = parts[0].clone()
        for key in mean.keys(True, True):
            if mean.get(key).is_floating_point():
                mean.set(key, torch.stack([part.get(key) for part in parts]).mean(0))
        if self.world_size > 1:
            import torch.distributed as dist

            for p in self.params:  # average the gradients over the ranks, as DistributedDataParallel does
                if p.grad is None:
                    p.grad = torch.zeros_like(p)
                dist.all_reduce(p.grad)
                p.grad.div_(self.world_size)
            mean = mean.apply(lambda x: _all_mean(x) if x.is_floating_point() else x)
        return self._step(mean, None)

    def _checked_total(self, loss_td: TensorDictBase, step: int) -> torch.Tensor:
        total = sum(v for k, v in loss_td.items() if k.startswith("loss_"))
        finite = bool(torch.isfinite(total))
        if self.world_size > 1:  # every rank stops together (else the others would wait forever)
            import torch.distributed as dist

            flag = torch.tensor([0.0 if finite else 1.0], device=total.device)
            dist.all_reduce(flag)
            finite = bool(flag.item() == 0)
        if not finite:
            bad = {k: float(v.detach()) for k, v in loss_td.items() if k.startswith("loss_")}
            raise NonFiniteLossError(f"non-finite loss at step {step}: {bad}")
        return total

    def _step(self, loss_td: TensorDictBase, total: torch.Tensor | None) -> TensorDictBase:
        if self.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.params, self.grad_clip)
        self.optimizer.step()
        out = loss_td.detach()
        if total is not None:
            out["loss"] = total.detach()
        return out


def _all_mean(x: torch.Tensor) -> torch.Tensor:
    import torch.distributed as dist

    x = x.clone()
    dist.all_reduce(x)
    return x / dist.get_world_size()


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


def _with_defaults(saved: dict[str, Any], model: torch.nn.Module) -> dict[str, Any]:
    """A checkpoint's model hparams with the constructor defaults of options added after it was written."""
    params = inspect.signature(type(model).__init__).parameters
    defaults = {k: p.default for k, p in params.items() if p.default is not inspect.Parameter.empty}
    return {**{k: v for k, v in defaults.items() if k in model.hparams and k not in saved}, **saved}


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
            ``{"ground truth": [N, T, 3, H, W], "prediction (prior)": [N, T, 3, H, W]}`` (float in
            [0, 1], CPU) and ``out/previews/step_XXXXXXX.gif``, e.g.
            :func:`evf_rl.evaluation.plots.video_grid_gif` (what the CLI passes). None: no previews
            (training sits below evaluation and does not draw by itself).

    Returns:
        A :class:`TrainResult`.

    Raises:
        NonFiniteLossError: a loss became NaN/inf (the last checkpoint stays intact).
        FileExistsError: ``out`` already holds a checkpoint and ``resume`` is False.

    Examples:
        >>> from evf_rl.config import preset
        >>> result = train(preset("debug"), data="data/demo", out="runs/evf-debug")  # doctest: +SKIP
    """

    out = Path(out)
    ckpt_path = out / CHECKPOINT_NAME
    world_size, rank = _distributed()
    lead = rank == 0  # only rank 0 writes checkpoints, logs, previews and summaries
    if world_size > 1 and config.meta.algorithm != "none":
        raise ValueError(f"meta-training ({config.meta.algorithm}) does not run under torchrun; "
                         "run SAVP-MAML in one process")
    total_steps = int(steps if steps is not None else config.optim.steps)
    if total_steps < 0:
        raise ValueError(f"steps must be >= 0, got {total_steps}")
    if ckpt_path.exists() and not resume:
        raise FileExistsError(f"{ckpt_path} exists: pass resume=True (--resume) or choose another --out")
    out.mkdir(parents=True, exist_ok=True)

    device = resolve_device(config.device)
    if world_size > 1 and device.type == "cuda":
        import os

        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)) % torch.cuda.device_count())
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    dc = config.data
    meta = config.meta.algorithm
    if meta not in ("none", "maml", "fomaml"):
        raise ValueError(f"unknown meta algorithm {meta!r}; choose 'none', 'maml' or 'fomaml'")
    if meta != "none" and make_update is None:

        make_update = functools.partial(
            MAMLUpdate, inner_steps=config.meta.inner_steps, inner_lr=config.meta.inner_lr,
            first_order=(meta == "fomaml"),
        )
    dataset = EpisodicDataset(
        data,
        split=dc.train_split,
        clip_length=dc.clip_length,
        support_size=dc.support_size,
        support_length=dc.support_length,
        # MAML adapts on the support clips as training clips, so it needs their actions
        with_actions=dc.support_actions or meta != "none",
        objects_per_batch=dc.objects_per_batch,
        seed=config.seed,
        image_size=config.model.image_size,  # frames are area-downsampled when the model is smaller
    )

    torch.manual_seed(config.seed)
    factory = make_model or make_world_model
    model_kwargs = config.model.world_model_kwargs(action_dim=dataset.action_dim, properties_dim=dataset.properties_dim)
    if config.loss.property_weight > 0:  # the teacher head regresses the dataset's hidden properties
        if dataset.properties_dim < 1:
            raise ValueError(f"property_weight > 0: the dataset {data} records no hidden properties")
        model_kwargs["property_dim"] = dataset.properties_dim
        model_kwargs.setdefault("oracle_frame", config.model.oracle_frame)
    model = factory(**model_kwargs).to(device)
    loss_fn = SetELBOLoss(
        model, beta=config.loss.beta, gamma=config.loss.gamma,
        beta_warmup_steps=config.loss.beta_warmup_steps, beta_warmup_start=config.loss.beta_warmup_start,
        motion_weight=config.loss.motion_weight, property_weight=config.loss.property_weight,
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=config.optim.lr)

    start_step, elapsed_before = 0, 0.0
    restored_metrics: dict[str, float] = {}
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, map_location=device)
        if _with_defaults(state["model_hparams"], model) != dict(model.hparams):
            raise ValueError(
                f"{ckpt_path}: checkpoint model {state['model_hparams']} differs from the config's "
                f"{dict(model.hparams)}"
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        if torch.cuda.is_available() and state["cuda_rng"]:
            torch.cuda.set_rng_state_all(state["cuda_rng"])
        start_step, elapsed_before = state["step"], state["elapsed_s"]
        restored_metrics = dict(state.get("metrics", {}))
        if lead:
            _truncate_csv_logs(out / "logs", start_step)
        log.info("resumed %s at step %d", ckpt_path, start_step)
    elif init_from is not None:
        source = load_checkpoint(init_from, map_location=device)
        if _with_defaults(source["model_hparams"], model) != dict(model.hparams):
            raise ValueError(
                f"{init_from}: its model {source['model_hparams']} differs from the config's {dict(model.hparams)}"
            )
        model.load_state_dict(source["model"])
        log.info("initialised from %s (step %d)", init_from, source["step"])
    if lead:
        atomic_write_text(out / "config.json", json.dumps(config.to_dict(), indent=2))

    logger = _make_logger(config.log.logger, out) if lead else None
    preview = None
    if config.log.gif_every > 0 and lead and preview_writer is not None:
        preview = _Preview(config, data, out, device, preview_writer)

    if make_update is None:
        if config.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision: expected 'fp32' or 'bf16', got {config.precision!r}")
        update = ELBOUpdate(loss_fn, optimizer, grad_clip=config.optim.grad_clip,
                            micro_batches=config.optim.grad_accumulation, world_size=world_size, rank=rank,
                            seed=config.seed, autocast_dtype=torch.bfloat16 if config.precision == "bf16" else None)

    else:
        if config.optim.grad_accumulation != 1:
            raise ValueError("grad_accumulation > 1 needs the default ELBO update (not MAML)")
        update = make_update(loss_fn, optimizer, grad_clip=config.optim.grad_clip)

    model.train()
    window: dict[str, list[float]] = {}
    final: dict[str, float] = restored_metrics
    seen_sequences = 0
    t0 = time.perf_counter()
    bar = tqdm(range(start_step, total_steps), initial=start_step, total=total_steps,
               disable=(None if progress is None else not progress) if lead else True,
               desc=f"train {config.model.kind}",
               dynamic_ncols=True)
    step = start_step
    # the shards as a TorchRL replay buffer: batch `step` is drawn with default_rng([seed, step])
    buffer = TensorDictReplayBuffer(
        storage=EpisodicStorage(dataset), sampler=EpisodicSampler(config.seed, start=start_step),
        collate_fn=EpisodicStorage.collate, batch_size=dc.batch_size,
    )
    for step in bar:
        batch = buffer.sample().exclude("index")
        # pinned host memory and a non-blocking copy on CUDA (the next sample overlaps the transfer)
        batch = batch.pin_memory().to(device, non_blocking=True) if device.type == "cuda" else batch.to(device)
        try:
            loss_td = update(batch, step)
        except NonFiniteLossError as err:
            raise NonFiniteLossError(f"{err}; the last good checkpoint is {ckpt_path} "
                                     "(lower the learning rate or enable grad clipping, then resume)") from None
        seen_sequences += dc.batch_size

        scalars = _scalar_metrics(loss_td)
        for k, v in scalars.items():
            window.setdefault(k, []).append(v)
        done = step + 1
        if done % config.log.log_every == 0 or done == total_steps:
            final = {k: float(np.mean(v)) for k, v in window.items()}
            for k, v in final.items():
                if logger is not None:
                    logger.log_scalar(f"train/{k}", v, step=done)
            window = {}
            bar.set_postfix(loss=f"{final['loss']:.4f}", psnr=f"{final.get('psnr', math.nan):.2f}")
        if lead and (done % config.log.checkpoint_every == 0 or done == total_steps):
            save_checkpoint(ckpt_path, model=model, optimizer=optimizer, step=done, config=config,
                            elapsed_s=elapsed_before + time.perf_counter() - t0, metrics=final)
        if preview is not None and (done % config.log.gif_every == 0 or done == total_steps):
            preview.write(model, done)
    bar.close()
    wall = time.perf_counter() - t0
    if not final and window:
        final = {k: float(np.mean(v)) for k, v in window.items()}
    if lead and total_steps == start_step and not ckpt_path.exists():
        save_checkpoint(ckpt_path, model=model, optimizer=optimizer, step=start_step, config=config)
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
    elapsed_total = elapsed_before + wall
    summary = {
        "steps": result.steps,
        "wall_time_s": elapsed_total,
        # over the whole run (all calls), so a run finished by a resume reports its real speed
        "sequences_per_s": result.steps * dc.batch_size / elapsed_total if elapsed_total > 0 else 0.0,
        "final_metrics": final,
        "model": config.model.kind,
        "preset": config.preset,
        "parameters": sum(p.numel() for p in model.parameters()),
        "meta": config.meta.algorithm,
        "init_from": str(init_from) if init_from is not None else None,
        "world_size": world_size,
        "grad_accumulation": config.optim.grad_accumulation,
    }
    if lead:
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return result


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
