"""The settings of ``evf-rl evaluate``: :class:`EvaluateCommandSettings`, whose adaptation rule defaults to
the one the evaluated SAVP-MAML runs were meta-trained with (:func:`resolve_adaptation_rule`).

SAVP-F and SAVP-MAML adapt with :func:`evf_rl.adaptation.finetune` (Adam). A SAVP-MAML run is
evaluated as it was meta-trained only when the test-time steps and learning rate are its inner
loop's, which its checkpoint records; the paper's SAVP-F takes 50 steps at 5e-4.

Reference: paper §Experiments (the SAVP-F and SAVP-MAML baselines: 5 support videos, 50 Adam steps at 5e-4).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from evf_rl.evaluation.prediction_settings import EvaluateSettings

__all__ = ["EvaluateCommandSettings", "resolve_adaptation_rule"]

_PAPER_FINETUNE = {"steps": EvaluateSettings.finetune_steps, "lr": EvaluateSettings.finetune_lr}
"""SAVP-F's rule in the paper, :class:`EvaluateSettings`' defaults: 50 Adam steps at 5e-4."""


@dataclass(kw_only=True)
class EvaluateCommandSettings(EvaluateSettings):
    """What ``evf-rl evaluate`` takes: :class:`EvaluateSettings`, with the adaptation rule left unset
    unless given (:meth:`resolved` fills it in from the runs' checkpoints)."""

    finetune_steps: int | None = None
    """Adam steps of the SAVP-F / SAVP-MAML adaptation (default: the SAVP-MAML runs' inner rule, read
    from their checkpoints, else the paper's 50)."""
    finetune_lr: float | None = None
    """Learning rate of that adaptation (default: the SAVP-MAML runs' inner rule, else the paper's 5e-4)."""

    def resolved(self) -> tuple[EvaluateSettings, list[str]]:
        """The :class:`EvaluateSettings` to evaluate with, and the warnings of :func:`resolve_adaptation_rule`.

        Raises:
            FileNotFoundError: a run has no checkpoint.
            ValueError: runs whose rules cannot share one call (:func:`resolve_adaptation_rule`).
        """
        rule = dataclasses.replace(self)
        warnings = resolve_adaptation_rule(rule)
        values = {f.name: getattr(rule, f.name) for f in dataclasses.fields(EvaluateSettings)}
        return EvaluateSettings(**values), warnings


def _read_rules(runs: list[Any]) -> tuple[dict[str, dict], list[str], list[str]]:
    """``(SAVP-MAML run -> its inner rule, plain SAVP runs, warnings)`` from the runs' checkpoints."""
    # lazy: reading checkpoints needs torch, which the command line's settings do not
    from evf_rl.adaptation.maml import finetune_rule
    from evf_rl.checkpoints import load_checkpoint

    rules: dict[str, dict] = {}
    plain_savp: list[str] = []
    warnings: list[str] = []
    for run in runs:
        state = load_checkpoint(run, map_location="cpu")
        meta = (state.get("config") or {}).get("meta") or {}
        if meta.get("algorithm", "none") in ("maml", "fomaml"):
            rule = finetune_rule(meta)
            if rule is None:
                warnings.append(f"{run}: meta-trained with an SGD inner loop ({meta.get('inner_steps')} steps at lr "
                                f"{meta.get('inner_lr')}); evaluation adapts with Adam, so its SAVP-MAML is not "
                                f"adapted as it was meta-trained (re-train it)")
            else:
                rules[str(run)] = rule
        elif state.get("model_hparams", {}).get("kind") == "savp":
            plain_savp.append(str(run))
    return rules, plain_savp, warnings


def resolve_adaptation_rule(settings: EvaluateCommandSettings) -> list[str]:
    """Set ``settings.finetune_steps`` / ``settings.finetune_lr`` so SAVP-MAML runs adapt as they were meta-trained.

    A SAVP-MAML run's inner loop is :func:`evf_rl.adaptation.finetune`'s rule; its steps and lr are
    read from the run's checkpoint (:func:`evf_rl.adaptation.maml.finetune_rule`). Values left unset
    (``None``) take that rule (SAVP-F runs, which share them, then need the same rule or a separate
    call), else the paper's 50 steps at 5e-4. Values given are kept.

    Args:
        settings: changed in place; any object with ``runs``, ``finetune_steps`` and ``finetune_lr``
            (the parsed ``evf-rl evaluate`` arguments too).

    Returns:
        Warnings to print (a value given or an old SGD-meta-trained run that breaks the match).

    Raises:
        FileNotFoundError: a run has no checkpoint.
        ValueError: SAVP-MAML runs with different rules, or a SAVP-MAML rule that differs from the
            paper's while plain SAVP runs (SAVP-F) are evaluated in the same call.
    """
    rules, plain_savp, warnings = _read_rules(list(getattr(settings, "runs", None) or []))
    explicit = {"steps": settings.finetune_steps, "lr": settings.finetune_lr}
    distinct = {(r["steps"], r["lr"]) for r in rules.values()}
    if len(distinct) > 1 and None in explicit.values():
        raise ValueError(f"SAVP-MAML runs meta-trained with different inner rules {rules}: evaluate them separately "
                         f"(or pass --finetune-steps and --finetune-lr)")
    resolved = dict(_PAPER_FINETUNE)
    if distinct:
        steps, lr = next(iter(distinct))
        resolved = {"steps": steps, "lr": lr}
        if plain_savp and resolved != _PAPER_FINETUNE and None in explicit.values():
            raise ValueError(
                f"SAVP-MAML runs {sorted(rules)} adapt with {steps} Adam steps at lr {lr:g} (their inner rule), while "
                f"SAVP-F ({', '.join(plain_savp)}) uses the paper's {_PAPER_FINETUNE['steps']} at "
                f"{_PAPER_FINETUNE['lr']:g}: evaluate them in separate calls (or pass both flags)"
            )
    for name, value in explicit.items():
        setattr(settings, f"finetune_{name}", resolved[name] if value is None else value)
    final = {"steps": settings.finetune_steps, "lr": settings.finetune_lr}
    for run, rule in rules.items():
        if rule != final:
            warnings.append(f"{run}: meta-trained with {rule['steps']} Adam steps at lr {rule['lr']:g}, but adapted "
                            f"with {final['steps']} at {final['lr']:g} (--finetune-steps/--finetune-lr)")
    return warnings
