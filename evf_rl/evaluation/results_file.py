"""Reading an ``evf-rl evaluate`` output back: its ``results.json``, one method's per-clip values, and
one configuration's lead pooled over several trainings scored on the same clips.

numpy only, so that scripts comparing evaluations start quickly (no torch import).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from evf_rl.evaluation.statistics import paired_bootstrap_ci

__all__ = ["check_same_clips", "load_evaluation", "pooled_lead", "single_psnr_per_clip"]


def load_evaluation(path: str | os.PathLike) -> dict[str, Any]:
    """The results of ``evf-rl evaluate --out DIR``: ``DIR/results.json`` (or that file itself).

    Raises:
        FileNotFoundError: there is no ``results.json``.
    """
    path = Path(path)
    file = path / "results.json" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"{file}: no results.json of evf-rl evaluate")
    return json.loads(file.read_text())


def single_psnr_per_clip(results: dict[str, Any], label: str, horizon: str, source: str = "results") -> np.ndarray:
    """``label``'s single-sample PSNR per clip (mean over the horizon's predicted frames), in clip order.

    Raises:
        KeyError: no such row or horizon, naming ``source`` and the methods it has.
    """
    try:
        return np.asarray(results["methods"][label]["horizons"][horizon]["per_clip"]["psnr"]["single"], float)
    except KeyError:
        raise KeyError(f"{source}: no single-sample PSNR of {label!r} at horizon {horizon} "
                       f"(its methods: {sorted(results.get('methods', {}))})") from None


def check_same_clips(named: Sequence[tuple[dict[str, Any], str]], note: str = "") -> None:
    """Raise ``ValueError`` naming the first evaluation (``(results, source name)``) that scores other
    clips than the first one; ``note`` is added after the two names (e.g. ``" (both at 8000 steps)"``)."""
    first, first_name = named[0]
    for results, name in named[1:]:
        if results.get("clips") != first.get("clips"):
            raise ValueError(f"{name} scores other clips than {first_name}{note}: evaluate both with the same --seed, "
                             "--split, --clips-per-object and data")


def pooled_lead(pairs: Sequence[tuple[dict[str, Any], str, str, str]], horizon: str) -> dict[str, Any]:
    """One configuration's single-sample PSNR lead at one horizon, over several trainings scored on the same
    clips (check them with :func:`check_same_clips`).

    Args:
        pairs: ``(results, method label, reference label, source name)``, one per training.
        horizon: e.g. ``"10"``.

    Returns:
        ``{"each": [PairedDifference per training], "pooled": PairedDifference of the per-clip means over the
        trainings, "sd_between": s.d. of the trainings' leads (ddof 1; NaN for one training), "method",
        "reference": [trainings, clips] PSNR}``.

    Raises:
        KeyError: a row or the horizon missing, naming its source.
    """
    method = np.stack([single_psnr_per_clip(r, m, horizon, n) for r, m, _, n in pairs])
    reference = np.stack([single_psnr_per_clip(r, ref, horizon, n) for r, _, ref, n in pairs])
    each = [paired_bootstrap_ci(a, b) for a, b in zip(method, reference)]
    leads = np.array([e.mean for e in each])
    return {"each": each, "pooled": paired_bootstrap_ci(method.mean(0), reference.mean(0)),
            "sd_between": float(leads.std(ddof=1)) if len(leads) > 1 else float("nan"),
            "method": method, "reference": reference}
