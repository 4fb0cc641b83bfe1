"""Training objectives: the set-level ELBO (a TorchRL ``LossModule``) and the terms that plug into it."""

from __future__ import annotations

from evf_rl.objectives.checked import NonFiniteLossError, check_finite, total_loss
from evf_rl.objectives.set_elbo import SetELBOLoss, gaussian_kl_standard
from evf_rl.objectives.terms import MOTION_THRESHOLD, LossTerm, MotionWeight, PropertyRegression, TwinDifference

__all__ = [
    "MOTION_THRESHOLD",
    "LossTerm",
    "MotionWeight",
    "NonFiniteLossError",
    "PropertyRegression",
    "SetELBOLoss",
    "TwinDifference",
    "check_finite",
    "gaussian_kl_standard",
    "total_loss",
]
