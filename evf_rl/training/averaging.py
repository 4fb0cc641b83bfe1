"""An exponential moving average of a model's weights (:class:`WeightAverage`).

At a constant learning rate the weights of one checkpoint wander around a minimum, so two
checkpoints 1,000 steps apart can score differently by more than the evaluation's own noise. The
average over the last ~``1 / (1 - decay)`` steps sits closer to the minimum's centre (Polyak
averaging; the "EMA" weights of many video and diffusion models).

The average is PyTorch's :class:`torch.optim.swa_utils.AveragedModel` with :func:`warm_up_ema` as its
``avg_fn``. What a checkpoint keeps of it (:meth:`WeightAverage.checkpoint_state`) is the layout runs
have always written, ``{"model": averaged state_dict, "updates": n, "decay": d}``, not
``AveragedModel``'s own ``state_dict`` (``module.``-prefixed names and ``n_averaged``), so checkpoints
written before and after the switch resume alike and ``RUN/ema`` stays a plain run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.optim.swa_utils import AveragedModel

__all__ = ["WeightAverage", "warm_up_ema"]


def warm_up_ema(decay: float) -> Callable[[torch.Tensor, torch.Tensor, torch.Tensor | int], torch.Tensor]:
    """The ``avg_fn`` of :class:`~torch.optim.swa_utils.AveragedModel` for an EMA with a warm-up.

    Own code because ``torch.optim.swa_utils.get_ema_avg_fn`` / ``get_ema_multi_avg_fn`` have no warm-up,
    and the runs this project has trained average with TensorFlow's ``ExponentialMovingAverage(num_updates)``
    one: with ``n = num_averaged`` (the updates already folded in, the initial weights counting as
    the 0th), the decay is ``d = min(decay, (1 + n) / (10 + n))``, so the first updates average over the
    few steps there are and the average does not keep the initial weights. Integer tensors (e.g.
    BatchNorm's ``num_batches_tracked``) take the model's value.

    Args:
        decay: the long-run decay, in (0, 1).

    Returns:
        ``avg_fn(averaged, current, num_averaged) -> new averaged tensor``:
        ``lerp(averaged, current, 1 - d)``.

    Examples:
        >>> f = warm_up_ema(0.5)
        >>> f(torch.tensor([0.0]), torch.tensor([1.0]), 1)  # d = min(0.5, 2 / 11)
        tensor([0.8182])
    """
    decay = float(decay)

    def average(averaged: torch.Tensor, current: torch.Tensor, num_averaged: torch.Tensor | int) -> torch.Tensor:
        if not averaged.is_floating_point():
            return current
        n = int(num_averaged)
        d = min(decay, (1 + n) / (10 + n))
        return torch.lerp(averaged, current.to(averaged.dtype), 1.0 - d)

    return average


class WeightAverage(AveragedModel):
    """An exponential moving average of ``model``'s floating-point parameters and buffers.

    An :class:`~torch.optim.swa_utils.AveragedModel` (``use_buffers=True``, ``avg_fn=warm_up_ema(decay)``)
    whose average starts at ``model``'s current weights: the constructor folds them in as the 0th
    update, so the ``n``-th :meth:`update_parameters` after it applies ``d = min(decay, (1 + n) / (10 + n))``.
    The averaged module (:attr:`module`) is a frozen copy in eval mode.

    Args:
        model: the trained module (never a ``DistributedDataParallel`` wrapper: the average's names are
            the model's).
        decay: the long-run decay, in (0, 1); 0.999 averages over about the last 1,000 steps.

    Raises:
        ValueError: ``decay`` outside (0, 1).

    Examples:
        >>> net = torch.nn.Linear(1, 1, bias=False)
        >>> with torch.no_grad():
        ...     _ = net.weight.fill_(0.0)
        >>> average = WeightAverage(net, decay=0.5)
        >>> with torch.no_grad():
        ...     _ = net.weight.fill_(1.0)
        >>> average.update_parameters(net)  # d = min(0.5, 2 / 11): 9/11 of the way to 1
        >>> round(average.module.weight.item(), 4), average.updates
        (0.8182, 1)
    """

    def __init__(self, model: torch.nn.Module, *, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"WeightAverage: decay must be in (0, 1), got {decay}")
        super().__init__(model, avg_fn=warm_up_ema(decay), use_buffers=True)
        self.decay = float(decay)
        self.eval().requires_grad_(False)
        self.update_parameters(model)  # n_averaged 0 -> 1: a copy of the model's weights, the 0th update

    @property
    def updates(self) -> int:
        """Updates since the average started (``n_averaged - 1``: the starting weights are not one)."""
        return int(self.n_averaged) - 1

    def checkpoint_state(self) -> dict[str, Any]:
        """What a checkpoint keeps: ``{"model": the averaged module's state_dict, "updates": n, "decay": d}``."""
        return {"model": self.module.state_dict(), "updates": self.updates, "decay": self.decay}

    def load_checkpoint_state(self, state: dict[str, Any]) -> None:
        """Restores :meth:`checkpoint_state`'s averaged weights and update count (the decay stays this
        object's, so a resumed run may change it).

        Raises:
            ValueError: ``state`` lacks ``"model"`` or ``"updates"``.
        """
        missing = {"model", "updates"} - set(state)
        if missing:
            raise ValueError(f"weight average state: missing {sorted(missing)}, got keys {sorted(state)}")
        self.module.load_state_dict(state["model"])
        self.n_averaged.fill_(int(state["updates"]) + 1)
