"""``--ship``: the finished runs' averaged weights and configs copied into ``pretrained/`` (no optimiser
state: a few MB each), so that a later ``reproduce`` uses them instead of training."""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from evf_rl.reproduce.options import SpecError
from evf_rl.reproduce.spec import Spec
from evf_rl.reproduce.steps import Layout, plan_steps
from evf_rl.run_dirs import CHECKPOINT_NAME, EMA_RUN
from evf_rl.utils.io import atomic_torch_save, atomic_write

__all__ = ["Shipped", "ship"]


@dataclass(frozen=True)
class Shipped:
    """One run copied (or, in a dry run, to be copied) into ``pretrained/``."""

    run: str
    source: Path
    target: Path
    bytes: int


def _copy(source: Path, target: Path) -> None:
    with open(source, "rb") as src:
        atomic_write(target, lambda f: shutil.copyfileobj(src, f), binary=True)


def ship(spec: Spec, layout: Layout, *, dry_run: bool = False) -> list[Shipped]:
    """Copies every run that ``spec``'s trainings list under ``pretrained:`` from ``runs/NAME/ema`` to
    ``pretrained/NAME`` (``checkpoint.pt`` and ``config.json``, each written atomically, the checkpoint
    last: a directory without it is not used).

    Only finished runs ship (their checkpoints hold the spec's steps, their configs are the spec's); a
    listed run that is absent from ``runs/`` but already under ``pretrained/`` is left as it is.

    Args:
        spec: the loaded spec (its own trainings ship; imported ones ship from their spec).
        layout: where ``runs/`` and ``pretrained/`` are.
        dry_run: only say what would be copied.

    Returns:
        The runs shipped (or to ship), with their sizes.

    Raises:
        SpecError: a listed run that is not finished (naming it and its status), and nothing is copied.
    """
    from_runs = Layout(layout.root, retrain=True)  # the runs' own status, whatever pretrained/ holds
    status = {s.name: s.status for s in plan_steps(spec, from_runs) if s.kind == "train"}
    todo, unfinished = [], []
    for name in spec.own_trainings:
        for seed in spec.trainings[name].pretrained:
            run = f"{name}-s{seed}"
            st = status[f"train:{run}"]
            if st.state == "done":
                todo.append(run)
            elif not (st.state == "missing" and (layout.pretrained(run) / CHECKPOINT_NAME).is_file()):
                unfinished.append(f"{run} ({st})")
    if unfinished:
        raise SpecError(f"--ship: runs not finished, nothing shipped: {', '.join(unfinished)}")
    shipped = []
    for run in todo:
        source, target = layout.run(run), layout.pretrained(run)
        averaged = spec.trainings[run.rsplit("-s", 1)[0]].ema
        weights = source / EMA_RUN / CHECKPOINT_NAME if averaged else source / CHECKPOINT_NAME
        for src in (source / "config.json", weights):
            if not src.is_file():
                raise SpecError(f"--ship: {src} is missing")
        if not dry_run:
            _copy(source / "config.json", target / "config.json")
            if averaged:
                _copy(weights, target / CHECKPOINT_NAME)
            else:
                _save_weights_only(weights, target / CHECKPOINT_NAME)
        size = (source / "config.json").stat().st_size + (
            (target / CHECKPOINT_NAME).stat().st_size if not dry_run else weights.stat().st_size)
        shipped.append(Shipped(run, source, target, size))
    return shipped


def _save_weights_only(source: Path, target: Path) -> None:
    """A run without a weight average ships its final weights: its checkpoint without the optimiser's
    state, the loss's extra parameters and the average (as an ``ema/`` checkpoint is written)."""
    # lazy: the checkpoint module (and torch) load only for --ship of such a run
    from evf_rl.checkpoints import load_checkpoint

    state = dict(load_checkpoint(source))
    state.update(optimizer=None)
    for key in ("ema", "loss"):
        state.pop(key, None)
    atomic_torch_save(state, target)
