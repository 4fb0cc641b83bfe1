"""The one training loop: EVF and SAVP, used by ``evf-rl train``, ``evf-rl demo`` and ``examples/``.

One step = sample an episodic batch (support + query of one object) → ``SetELBOLoss`` → Adam.
The loop owns the run directory::

    RUN/
      checkpoint.pt     atomic (temp file + os.replace): model, optimiser, step, RNG state, config
      config.json       the resolved TrainConfig
      logs/             the TorchRL logger's (``log.logger``: csv, tensorboard; wandb/ or mlruns/ beside):
                        scalars, the config as hyperparameters, the previews as videos
      previews/         GIFs of imagined (prior) predictions vs ground truth on unseen objects
      summary.json      final metrics, wall time, throughput
      ema/checkpoint.pt with ``optim.ema_decay > 0``: a run whose model is the weights' moving average
                        (:class:`WeightAverage`, a ``torch.optim.swa_utils.AveragedModel``)

Reliability:

- Resuming (``resume=True``) restores weights, Adam moments, the step and the torch RNG; batches are
  drawn with a generator seeded by ``(seed, step)``, so a resumed run ends with exactly the weights of an
  uninterrupted one.
- A non-finite loss stops training with :class:`NonFiniteLossError` *before* the optimiser step; the
  last checkpoint on disk is the last good state.
- Checkpoints load with ``torch.load(weights_only=True)``.

Reference: paper §Stochastic Lower Bound (the objective); the authors' released training settings.
"""

from evf_rl.checkpoints import (  # re-exported: the checkpoint API predates its own module
    CHECKPOINT_NAME,
    EMA_RUN,
    NonFiniteLossError,
    load_checkpoint,
    load_world_model,
    resolve_device,
    run_name,
    save_checkpoint,
)
from evf_rl.training.averaging import WeightAverage, warm_up_ema
from evf_rl.training.loop import TrainResult, train
from evf_rl.training.update import ELBOUpdate

__all__ = [
    "CHECKPOINT_NAME",
    "ELBOUpdate",
    "EMA_RUN",
    "NonFiniteLossError",
    "TrainResult",
    "WeightAverage",
    "load_checkpoint",
    "load_world_model",
    "resolve_device",
    "run_name",
    "save_checkpoint",
    "train",
    "warm_up_ema",
]
