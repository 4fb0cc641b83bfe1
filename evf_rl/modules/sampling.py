"""How the world model's parts draw their latents: TorchRL's exploration type decides.

``ExplorationType.RANDOM`` (or none set, the default) draws reparameterised samples; ``MODE``, ``MEAN``
and ``DETERMINISTIC`` take each Normal's mean. A ``torch.Generator`` makes the draws reproducible
(best-of-N evaluation and the planners pass one).
"""

from __future__ import annotations

import torch
from torchrl.envs.utils import ExplorationType, exploration_type

__all__ = ["explores", "gaussian_draw", "standard_normal"]


def explores() -> bool:
    """Whether the current TorchRL exploration type samples: ``RANDOM``, or none set (the default).

    Examples:
        >>> from torchrl.envs.utils import set_exploration_type
        >>> explores()
        True
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     explores()
        False
    """
    kind = exploration_type()
    return kind is None or kind == ExplorationType.RANDOM


def standard_normal(like: torch.Tensor, *, generator: torch.Generator | None = None) -> torch.Tensor:
    """N(0, I) noise of ``like``'s shape, dtype and device, drawn with ``generator`` (on its own device).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> torch.equal(standard_normal(torch.zeros(3), generator=g), torch.randn(3, generator=torch.Generator().manual_seed(0)))
        True
    """
    if generator is None:
        return torch.randn(like.shape, device=like.device, dtype=like.dtype)
    return torch.randn(like.shape, generator=generator, device=generator.device).to(like.device, like.dtype)


def gaussian_draw(loc: torch.Tensor, scale: torch.Tensor, *, generator: torch.Generator | None = None) -> torch.Tensor:
    """``loc + scale · ε`` under exploration (:func:`explores`), else ``loc``.

    Examples:
        >>> from torchrl.envs.utils import set_exploration_type
        >>> with set_exploration_type(ExplorationType.MEAN):
        ...     gaussian_draw(torch.zeros(2), torch.ones(2)).tolist()
        [0.0, 0.0]
    """
    if not explores():
        return loc
    return loc + scale * standard_normal(loc, generator=generator)
