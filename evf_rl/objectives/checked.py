"""The objective a step optimises, checked: :func:`total_loss` sums a loss TensorDict's ``loss_*``
terms, and :func:`check_finite` raises :class:`NonFiniteLossError` naming every term before any
parameter is touched. Training, finetuning and MAML all step through these."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["NonFiniteLossError", "check_finite", "total_loss"]


class NonFiniteLossError(RuntimeError):
    """Raised when a loss term becomes NaN/inf; the last checkpoint on disk is left intact."""


def total_loss(loss_td: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` terms of a loss TensorDict (what the training loop optimises)."""
    terms = [v for k, v in loss_td.items() if isinstance(k, str) and k.startswith("loss_")]
    if not terms:
        raise ValueError(f"the loss returned no 'loss_*' terms (keys: {list(loss_td.keys())})")
    return sum(terms)


def check_finite(loss_td: TensorDictBase, total: torch.Tensor, what: str, *, finite: bool | None = None,
                 hint: str = "") -> torch.Tensor:
    """Returns ``total`` if it is finite, else raises :class:`NonFiniteLossError`
    ``"<what>: {term: value, ...}<hint>"``.

    Args:
        loss_td: the loss TensorDict (its ``loss_*`` terms are named in the error).
        total: their sum.
        what: the start of the message, e.g. ``"non-finite loss at step 12"``.
        finite: a verdict reached elsewhere (e.g. agreed over distributed ranks) instead of
            ``torch.isfinite(total)``.
        hint: appended to the message (what to try).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"loss_a": torch.tensor(1.0), "loss_b": torch.tensor(float("nan"))}, [])
        >>> check_finite(td, total_loss(td), "non-finite loss at step 3")
        Traceback (most recent call last):
        ...
        evf_rl.objectives.checked.NonFiniteLossError: non-finite loss at step 3: {'loss_a': 1.0, 'loss_b': nan}
    """
    if finite is None:
        finite = bool(torch.isfinite(total))
    if not finite:
        bad = {k: float(v.detach()) for k, v in loss_td.items() if isinstance(k, str) and k.startswith("loss_")}
        raise NonFiniteLossError(f"{what}: {bad}{hint}")
    return total
