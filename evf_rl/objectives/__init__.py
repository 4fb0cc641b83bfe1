"""Training objectives (TorchRL ``LossModule`` subclasses)."""

from __future__ import annotations

from evf_rl.objectives.set_elbo import SetELBOLoss

__all__ = ["SetELBOLoss"]
