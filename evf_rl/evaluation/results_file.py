"""Reading an ``evf-rl evaluate`` output back: its ``results.json``, a method's row by its label, one
method's per-clip values, its support-swap drop, the windows of predicted frames its paired differences
are grouped in, and one configuration's lead pooled over several trainings scored on the same clips; and
one task/split table of an ``evf-rl plan`` output.

numpy only, so that scripts comparing evaluations start quickly (no torch import).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from evf_rl.evaluation.statistics import paired_bootstrap_ci
from evf_rl.run_dirs import EMA_RUN, run_name

__all__ = ["check_same_clips", "clip_difference", "frame_windows", "load_evaluation", "load_plan_table", "method_label",
           "pooled_lead", "single_psnr_per_clip", "swap_difference", "swap_drop_per_clip"]

_NAMED = re.compile(r"^(?P<base>.+?) \((?P<run>[^()]+)\)$")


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


def _run_is(run: str | None, name: str) -> bool:
    """Whether ``run`` (a row's run directory) is the run ``name``, a weight average's ``NAME/ema`` and its
    shipped copy alike, or a run of the training ``name`` (``name-sSEED``)."""
    if run is None:
        return False
    have, want = (n.removesuffix("/" + EMA_RUN) for n in (run_name(run), name))
    return have == want or re.fullmatch(re.escape(want) + r"-s\d+", have) is not None


def method_label(rows: Mapping[str, Mapping[str, Any]], wanted: str, source: str = "results") -> str:
    """The label of the row that ``wanted`` names among an evaluation's method rows (``results["methods"]``,
    or a plan table's ``"methods"``: label -> ``{"base", "run", ...}``).

    ``wanted`` is a label as the evaluation wrote it, or a method name and a run: ``"BASE (RUN)"`` finds
    the row of method ``BASE`` from ``RUN`` whether or not the evaluation appended the run's name (it does
    only where a method name repeats), and ``RUN``, ``RUN/ema`` and a run's shipped copy alike; ``RUN`` may
    also be a training's name, for the one row from any of its seeds. A bare ``"BASE"`` that the evaluation
    did not write as a label finds the one row of that method.

    Raises:
        KeyError: no row, or several, that ``wanted`` names; the message names ``source`` and its labels.

    Examples:
        >>> rows = {"oracle (oracle-s0/ema)": {"base": "oracle", "run": "runs/oracle-s0/ema"},
        ...         "oracle (oracle-pose-s0/ema)": {"base": "oracle", "run": "runs/oracle-pose-s0/ema"}}
        >>> method_label(rows, "oracle (oracle-s0)"), method_label(rows, "oracle (oracle-pose)")
        ('oracle (oracle-s0/ema)', 'oracle (oracle-pose-s0/ema)')
    """
    if wanted in rows:
        return wanted
    named = _NAMED.match(wanted)
    base = named["base"] if named else wanted
    found = [label for label, row in rows.items()
             if row.get("base") == base and (named is None or _run_is(row.get("run"), named["run"]))]
    if len(found) == 1:
        return found[0]
    if not found:
        raise KeyError(f"{source}: no method {wanted!r} (its methods: {sorted(rows)})")
    raise KeyError(f"{source}: {wanted!r} names {len(found)} rows, {found}: name the run, 'BASE (RUN)', or "
                   f"its training, 'BASE (TRAINING)'")


def swap_difference(results: dict[str, Any], label: str, against: str, horizon: str, source: str = "results",
                    metric: str = "psnr") -> dict[str, Any]:
    """``label``'s support-swap drop ``own - against`` (``"twin"`` or ``"random"``) at a horizon, as
    ``evf-rl evaluate --swap`` computed it: ``{"mean", "ci_low", "ci_high", "n", "se", ...}``.

    Raises:
        KeyError: no swap drop of that row, horizon or partner (naming ``source`` and the swapped rows), or
            one that the evaluation could not compute (its note).
    """
    methods = (results.get("swap") or {}).get("methods") or {}
    try:
        drop = methods[label]["horizons"][horizon]["differences"][f"own - {against}"][metric]
    except KeyError:
        raise KeyError(f"{source}: no support-swap {metric} drop own - {against} of {label!r} at horizon {horizon} "
                       f"(its swapped methods: {sorted(methods)})") from None
    if "note" in drop:
        raise KeyError(f"{source}: the support-swap drop own - {against} of {label!r}: {drop['note']}")
    return drop


def swap_drop_per_clip(results: dict[str, Any], label: str, against: str, horizon: str, source: str = "results",
                       metric: str = "psnr") -> np.ndarray:
    """``label``'s per-clip support-swap drop ``own - against`` (the single seeded sample of each clip).

    Raises:
        KeyError: no swap values of that row or horizon, naming ``source`` and the swapped rows.
    """
    methods = (results.get("swap") or {}).get("methods") or {}
    try:
        per_clip = methods[label]["horizons"][horizon]["per_clip"]
        return np.asarray(per_clip["own"][metric], float) - np.asarray(per_clip[against][metric], float)
    except KeyError:
        raise KeyError(f"{source}: no per-clip support-swap {metric} of {label!r} against {against} at horizon "
                       f"{horizon} (its swapped methods: {sorted(methods)})") from None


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


def clip_difference(a: Sequence[Any] | None, b: Sequence[Any] | None) -> str | None:
    """Where two evaluations' ``"clips"`` lists first differ, in words (``"clip 1: {...} against {...}"``, or
    ``"2 against 3 clips"``); ``None`` when they are the same clips.

    Examples:
        >>> clip_difference([{"object_id": 50, "start": 0}], [{"object_id": 50, "start": 9}])
        "clip 0: {'object_id': 50, 'start': 0} against {'object_id': 50, 'start': 9}"
        >>> clip_difference([{"object_id": 50, "start": 0}], [])
        '1 against 0 clips'
    """
    a, b = list(a or []), list(b or [])
    if a == b:
        return None
    if len(a) != len(b):
        return f"{len(a)} against {len(b)} clips"
    i = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y)
    return f"clip {i}: {a[i]} against {b[i]}"


def frame_windows(horizons: tuple[int, ...]) -> list[tuple[int, int]]:
    """The predicted frames ``(first, last)`` (1-based) that ``evf-rl evaluate`` groups its paired differences
    by (``"frame_windows"``): the first frame alone, then the frames up to each horizon.

    Examples:
        >>> frame_windows((10, 20))
        [(1, 1), (2, 10), (11, 20)]
    """
    edges = sorted({1, *horizons})
    return [(a + 1, b) for a, b in zip([0] + edges[:-1], edges)]


def check_same_clips(named: Sequence[tuple[dict[str, Any], str]], note: str = "") -> None:
    """Raise ``ValueError`` naming the first evaluation (``(results, source name)``) that scores other
    clips than the first one, and where they differ (:func:`clip_difference`); ``note`` is added after the
    two names (e.g. ``" (both at 8000 steps)"``)."""
    first, first_name = named[0]
    for results, name in named[1:]:
        where = clip_difference(first.get("clips"), results.get("clips"))
        if where is not None:
            raise ValueError(f"{name} scores other clips than {first_name}{note}: evaluate both with the same --seed, "
                             f"--split, --clips-per-object and data (first difference: {where})")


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


def load_plan_table(path: str | os.PathLike, *, task: str, split: str | None = None) -> dict[str, Any]:
    """One task/split table of ``evf-rl plan --out DIR``: ``DIR/results.json`` (or that file itself) keeps every
    table under ``results/<task>/<split>``, and the last call's at the top level.

    Args:
        path: the output directory or its ``results.json``.
        task: ``"reposition"`` or ``"track"``.
        split: ``"seen"`` or ``"unseen"``; ``None``: the split of the file's top-level table (the last call's).

    Returns:
        The table: ``{"task", "split", "settings", "seeds", "methods": {label: {"episodes", ...}}, ...}``; a file
        holding a single table at its top level (no ``"results"``) is that table.

    Raises:
        FileNotFoundError: there is no ``results.json``.
        ValueError: the file holds no table of that task and split (the message names the one it holds).
    """
    path = Path(path)
    file = path / "results.json" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"{file}: no results.json of evf-rl plan")
    entry = json.loads(file.read_text())
    split = entry.get("split") if split is None else split
    blocks = entry.get("results", {}).get(task, {})
    if split in blocks:  # a directory with several tasks or splits keeps each under results/<task>/<split>
        return blocks[split]
    if entry.get("task") != task or entry.get("split") != split:
        raise ValueError(f"{file}: no {task}/{split} table (it holds {entry.get('task')}/{entry.get('split')})")
    return entry
