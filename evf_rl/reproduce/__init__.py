"""``evf-rl reproduce experiments/NAME.yaml``: one declarative spec per study, run in order (data,
trainings in dependency order, evaluations, claims), skipping what is done and resuming what was cut off.

A thin runner over the library's own commands, not Snakemake or DVC: ``evf-rl generate`` validates and
completes its shards and ``evf-rl train --resume`` continues exactly, so the runner needs only an order,
done-checks and a dry run, in a few hundred lines and without a second language.

- :mod:`~evf_rl.reproduce.spec` loads and checks a spec (:func:`load_spec`);
- :mod:`~evf_rl.reproduce.steps` expands it into :class:`Step` s with their commands and statuses, and
  resolves the runs it names (``pretrained/NAME`` when shipped, else ``runs/NAME[/ema]``);
- :mod:`~evf_rl.reproduce.claims` computes the claims into ``results/NAME/claims.json`` and
  ``results/headline.json``;
- :mod:`~evf_rl.reproduce.ship` copies finished runs' averaged weights into ``pretrained/``;
- :mod:`~evf_rl.reproduce.runner` runs the steps as ``python -m evf_rl COMMAND ...`` subprocesses
  (:func:`main`, :class:`ReproduceSettings`).

The spec format and the command are described in ``docs/experiments.md``.
"""

from __future__ import annotations

from evf_rl.reproduce.claims import ClaimError, compute_claims, write_claims
from evf_rl.reproduce.options import SpecError
from evf_rl.reproduce.runner import (
    ReproduceSettings,
    add_arguments,
    describe,
    main,
    run_streaming,
    settings_from_namespace,
)
from evf_rl.reproduce.ship import Shipped, ship
from evf_rl.reproduce.spec import ClaimSpec, DataSpec, EvaluationSpec, RunRef, Spec, TrainingSpec, load_spec
from evf_rl.reproduce.steps import Layout, Status, Step, plan_steps

__all__ = [
    "ClaimError", "ClaimSpec", "DataSpec", "EvaluationSpec", "Layout", "ReproduceSettings", "RunRef", "Shipped", "Spec",
    "SpecError", "Status", "Step", "TrainingSpec", "add_arguments", "compute_claims", "describe", "load_spec", "main",
    "plan_steps", "run_streaming", "settings_from_namespace", "ship", "write_claims",
]
