"""The results index (``evf-rl report``, the last step of ``make results``).

``make results`` regenerates every number and figure the README reports, from trained runs: the
adaptation-signal benchmark, ``evf-rl evaluate`` (video prediction with paired statistics and the
support swap) and ``evf-rl plan`` (visual MPC). This module gathers what those wrote into one
``results/README.md``: a table of the training runs (read from each run's ``summary.json`` and
``config.json``), then each section's Markdown as written, and links to the pictures found beside
them. It computes nothing itself, so the index can never disagree with the files it points at.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from evf_rl.utils.io import atomic_write_text
from evf_rl.config import PRESETS
from evf_rl.run_dirs import run_name

__all__ = ["ReportSettings", "training_table", "write_report"]

_PICTURES = (".png", ".gif")


@dataclass(kw_only=True)
class ReportSettings:
    """What ``evf-rl report`` takes: :func:`write_report`'s arguments (the command's options are derived
    from these fields, :mod:`evf_rl.settings`)."""

    out: Path
    """Results directory (README.md is written there)."""
    runs: tuple[Path, ...] = field(default=(), metadata={"nargs": "*"})
    """Training run directories for the run table."""
    sections: tuple[tuple[str, Path], ...] = field(default=(), metadata={"flag": "--section",
                                                                        "metavar": ("TITLE", "PATH")})
    """A section: a Markdown/text file, or a directory with results.md (repeatable)."""
    command: str | None = None
    """The command that regenerates the directory."""


def _sizes_away_from_preset(config: dict) -> list[str]:
    """``image_size=...`` / ``ngf=...`` where the run set them away from its named preset's."""
    name, model = config.get("preset"), config.get("model", {})
    if name not in PRESETS:
        return []
    default = PRESETS[name]().model
    return [f"{key}={model[key]}" for key in ("image_size", "ngf")
            if key in model and model[key] != getattr(default, key)]


def _run_row(run: Path) -> str:
    summary_path, config_path = run / "summary.json", run / "config.json"
    if not summary_path.exists():
        raise FileNotFoundError(f"{summary_path}: missing (is {run} a finished `evf-rl train` run?)")
    summary = json.loads(summary_path.read_text())
    config = json.loads(config_path.read_text()) if config_path.exists() else {}
    model = config.get("model", {})
    kind = summary.get("model", model.get("kind", "?"))
    options = [f"conditioning={model.get('conditioning', 'concat')}"]
    options += _sizes_away_from_preset(config)
    if model.get("interaction_dim", 0) > 0:
        options.append(f"interaction_dim={model['interaction_dim']}")
    if kind == "evf":
        options.append(f"context_query={model.get('context_query', False)}")
    if kind == "oracle":
        options.append(f"oracle_frame={model.get('oracle_frame', 'image')}")
        if model.get("oracle_properties", "true") != "true":
            options.append(f"oracle_properties={model['oracle_properties']}")
    if summary.get("meta", "none") != "none":
        options.append(f"meta={summary['meta']}")
    if kind == "evf" and model.get("experience_encoder", "conv") != "conv":
        options.append(f"experience_encoder={model['experience_encoder']}")
    # the training options that change a run, where set away from their defaults (absent in older configs)
    loss, data = config.get("loss", {}), config.get("data", {})
    if data.get("pair_twins"):
        options.append("pair_twins")
    options += [f"{name}={loss[name]:g}" for name in ("twin_weight", "motion_weight", "property_weight")
                if loss.get(name, 0) > 0]
    optim = config.get("optim", {})
    if optim.get("lr", 1e-3) != 1e-3:  # every preset's rate; a resumed run may lower it
        options.append(f"lr={optim['lr']:g}")
    if optim.get("lr_milestones"):
        options.append(f"lr×{optim.get('lr_decay', 0.1):g} from step {'/'.join(map(str, optim['lr_milestones']))}")
    if optim.get("ema_decay", 0) > 0:  # the run also holds RUN/ema, its weights' moving average
        options.append(f"ema_decay={optim['ema_decay']:g}")
    if config.get("seed", 0) != 0:
        options.append(f"seed={config['seed']}")
    if summary.get("init_from"):  # its steps count from another run's weights (PARENT/ema for an average)
        options.append(f"from {run_name(summary['init_from'])}")
    metrics = summary.get("final_metrics", {})
    kl_c = metrics.get("kl_context_raw")
    return (f"| `{run.name}` | {kind} | {', '.join(options)} | {summary.get('steps', '?')} | "
            f"{summary.get('parameters', '?'):,} | {summary.get('wall_time_s', float('nan')) / 60:.1f} min | "
            f"{summary.get('sequences_per_s', float('nan')):.2f} | "
            f"{'–' if kl_c is None or kind != 'evf' else f'{kl_c:.2f}'} |")


def training_table(runs: Sequence[str | os.PathLike]) -> str:
    """A Markdown table of training runs: kind, options, steps, parameters, wall time, speed, KL(c).

    Args:
        runs: run directories written by ``evf-rl train``.

    Raises:
        FileNotFoundError: a run has no ``summary.json`` (naming it).
    """
    rows = [_run_row(Path(r)) for r in runs]
    head = ("| run | kind | options | steps | parameters | wall time | sequences/s | final KL(c) (nats) |\n"
            "|---|---|---|---|---|---|---|---|")
    return "\n".join([head, *rows])


def write_report(
    out: str | os.PathLike,
    *,
    runs: Sequence[str | os.PathLike] = (),
    sections: Sequence[tuple[str, str | os.PathLike]] = (),
    command: str | None = None,
) -> Path:
    """Write ``out/README.md``: the training runs, then each section's file, then its pictures.

    Args:
        out: the results directory.
        runs: training run directories for the table of runs.
        sections: ``(title, path)`` pairs; a path is a Markdown/text file (included as it is; text
            files are fenced), with links to the ``.png`` / ``.gif`` files of its stem beside it, or a
            directory whose ``results.md`` is included, with links to the ``.png`` / ``.gif`` files in it.
        command: the command that regenerates the directory (written at the top).

    Returns:
        the path of the index.

    Raises:
        FileNotFoundError: a section's file (or a directory's ``results.md``) is missing.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts = ["# Results", ""]
    if command:
        parts += [f"Regenerated by `{command}`; every number below is copied from the files it names.", ""]
    if runs:
        parts += ["## Training runs", "", training_table(runs), ""]
    for title, path in sections:
        path = Path(path)
        text_path = path / "results.md" if path.is_dir() else path
        if not text_path.exists():
            raise FileNotFoundError(f"{text_path}: missing for section {title!r}")
        text = text_path.read_text().strip()
        parts += [f"## {title}", "", f"From `{text_path}`:", ""]
        parts += [text if text_path.suffix == ".md" else f"```\n{text}\n```", ""]
        if path.is_dir():  # every picture below it
            pictures = sorted(p for p in path.rglob("*") if p.suffix in _PICTURES)
            names = [str(p.relative_to(path)) for p in pictures]
        else:  # the pictures beside it with its stem (wide_seeds.txt: wide_seeds.png)
            pictures = [q for q in map(path.with_suffix, _PICTURES) if q.exists()]
            names = [q.name for q in pictures]
        if pictures:
            parts += ["Pictures: " + ", ".join(f"[{n}]({os.path.relpath(q, out)})" for n, q in zip(names, pictures)), ""]
    index = out / "README.md"
    atomic_write_text(index, "\n".join(parts))
    return index
