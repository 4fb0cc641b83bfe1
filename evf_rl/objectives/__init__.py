"""Training objectives (TorchRL ``LossModule`` subclasses)."""

from __future__ import annotations

from evf_rl.objectives.checked import NonFiniteLossError, check_finite, total_loss
from evf_rl.objectives.set_elbo import SetELBOLoss

__all__ = ["NonFiniteLossError", "SetELBOLoss", "check_finite", "total_loss"]
