"""Gradient-based adaptation baselines: SAVP-F (finetuning) and SAVP-MAML (meta-learning).

- :func:`finetune`: a copy of a trained model finetuned on one object's support clips (SAVP-F).
- :class:`MAMLUpdate`: one (first- or second-order) MAML meta-step, pluggable into
  :func:`evf_rl.training.train` as ``make_update``; :func:`adapt_parameters` is its inner loop.

Reference: EVF paper §Experiments (baselines SAVP-F and SAVP-MAML).
"""

from __future__ import annotations

from evf_rl.adaptation.finetune import finetune, support_as_queries
from evf_rl.adaptation.maml import (
    MAMLUpdate,
    adapt_parameters,
    task_indices,
    trainable_parameters,
)

__all__ = [
    "MAMLUpdate",
    "adapt_parameters",
    "finetune",
    "support_as_queries",
    "task_indices",
    "trainable_parameters",
]
