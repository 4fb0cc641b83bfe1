"""The methods an evaluation compares, loaded from run directories, with one label rule.

``evf-rl evaluate`` and ``evf-rl plan`` both turn ``--runs`` into :class:`Method` rows: each run's
checkpoint gives its model kind and meta-training algorithm, a command-specific ``bases`` function
maps them to method names (e.g. one SAVP run is both ``SAVP`` and ``SAVP-F`` in evaluate), and the
labels are the names, made unique by the run's directory name where a name repeats (then by
``#n`` where two run directories share a name).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from evf_rl.checkpoints import load_checkpoint, load_world_model, run_name

__all__ = ["Method", "methods_from_runs", "unique_labels"]


@dataclass
class Method:
    """One row of an evaluation: a label, its method name (``base``) and, for learned ones, the model."""

    label: str
    base: str
    run: Path | None = None
    model: torch.nn.Module | None = None
    config: dict = field(default_factory=dict)
    support_mode: str = "dataset"
    """EVF in control: ``"dataset"`` (given clips), ``"online"`` (its own pushes) or ``"none"``."""

    @property
    def adapts(self) -> bool:
        """Whether the method adapts its weights on the support set (finetuning, MAML)."""
        return self.base in ("SAVP-F", "SAVP-MAML")


def unique_labels(methods: list[Method]) -> list[Method]:
    """Makes labels unique in place: ``base (run name)`` where a label repeats, then ``#n``."""
    counts: dict[str, int] = {}
    for m in methods:
        counts[m.label] = counts.get(m.label, 0) + 1
    for m in methods:
        if counts[m.label] > 1 and m.run is not None:
            m.label = f"{m.base} ({run_name(m.run)})"
    seen: dict[str, int] = {}
    for m in methods:  # run dirs with the same name in different folders
        n = seen[m.label] = seen.get(m.label, 0) + 1
        if n > 1:
            m.label = f"{m.label} #{n}"
    return methods


def methods_from_runs(runs: Sequence[str | os.PathLike], *, device: torch.device,
                      bases: Callable[[str | None, str, Path], list[str]]) -> list[Method]:
    """Loads each run's model and makes one :class:`Method` per name ``bases(kind, algorithm, run)``.

    Raises:
        FileNotFoundError, ValueError: a run without a readable checkpoint (named), or one that
            ``bases`` refuses.
    """

    methods: list[Method] = []
    for run in runs:
        run = Path(run)
        state = load_checkpoint(run, map_location="cpu")
        kind = state["model_hparams"].get("kind")
        config = state.get("config") or {}
        algorithm = (config.get("meta") or {}).get("algorithm", "none")
        names = bases(kind, algorithm, run)
        model = load_world_model(run, device=device)
        methods += [Method(label=b, base=b, run=run, model=model, config=config) for b in names]
    return unique_labels(methods)
