"""An exponential moving average of a model's weights (:class:`WeightAverage`).

At a constant learning rate the weights of one checkpoint wander around a minimum, so two
checkpoints 1,000 steps apart can score differently by more than the evaluation's own noise. The
average over the last ~``1 / (1 - decay)`` steps sits closer to the minimum's centre (Polyak
averaging; the "EMA" weights of many video and diffusion models).
"""

from __future__ import annotations

import copy
from typing import Any

import torch

__all__ = ["WeightAverage"]


class WeightAverage:
    """An exponential moving average of ``model``'s floating-point parameters and buffers.

    After each optimiser step, :meth:`update` moves every averaged tensor towards the model's by
    ``1 - d``, with ``d = min(decay, (1 + n) / (10 + n))`` at the ``n``-th update: the first updates
    average over the few steps there are (the warm-up of TensorFlow's ``ExponentialMovingAverage``),
    so the average does not keep the initial weights. Integer buffers are copied.

    Args:
        model: the trained module; the average starts as a frozen copy of it, in eval mode.
        decay: the long-run decay, in (0, 1); 0.999 averages over about the last 1,000 steps.

    Examples:
        >>> net = torch.nn.Linear(1, 1, bias=False)
        >>> average = WeightAverage(net, decay=0.5)
        >>> with torch.no_grad():
        ...     _ = net.weight.fill_(1.0)
        >>> average.update(net)  # d = min(0.5, 2 / 11)
    """

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"WeightAverage: decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.updates = 0
        self.model = copy.deepcopy(model).eval().requires_grad_(False)

    def rate(self) -> float:
        """The decay :meth:`update` applies next."""
        n = self.updates + 1
        return min(self.decay, (1 + n) / (10 + n))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Moves the average towards ``model``'s current weights (same architecture)."""
        d = self.rate()
        current = model.state_dict()
        for name, tensor in self.model.state_dict().items():
            source = current[name].detach()
            if tensor.is_floating_point():
                tensor.lerp_(source.to(tensor.dtype), 1.0 - d)
            else:
                tensor.copy_(source)
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "updates": self.updates, "decay": self.decay}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores the averaged weights and the update count (the decay stays this object's)."""
        self.model.load_state_dict(state["model"])
        self.updates = int(state["updates"])
