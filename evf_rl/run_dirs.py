"""The layout of a run directory, standard library only: its checkpoint file, the sub-run that keeps a
weight average, and a run's name in labels and tables.

``evf_rl.checkpoints`` (which needs torch) re-exports all three; what only names runs (the results
report, scripts that read tables) imports them from here and starts without torch.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CHECKPOINT_NAME", "EMA_RUN", "run_name"]

CHECKPOINT_NAME = "checkpoint.pt"
EMA_RUN = "ema"
"""The sub-directory of a run that keeps a weight average: a run whose model is the averaged weights."""


def run_name(run: str | os.PathLike) -> str:
    """A run's name in labels and tables: its directory's name, or ``PARENT/ema`` for a weight
    average's run (every such run's own directory is named ``ema``)."""
    run = Path(run)
    return f"{run.parent.name}/{run.name}" if run.name == EMA_RUN and run.parent.name else run.name
