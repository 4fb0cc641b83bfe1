"""The numbers a spec claims, computed from its evaluations' ``results.json``, and where they are written:
``results/SPEC/claims.json`` and, merged with the other specs' claims, ``results/headline.json``.

Each claim is ``{value, ci: [lo, hi], n, unit, what, spec}``; the kinds:

- ``lead``: single-sample PSNR over the first K predicted frames, method minus reference, paired per
  clip; over several evaluations (trainings scored on the same clips) the per-clip values are averaged
  first; a paired percentile-bootstrap interval (:func:`~evf_rl.evaluation.results_file.pooled_lead`).
- ``swap``: own minus swapped context (twin or random), as ``evf-rl evaluate --swap`` computed it.
- ``share``: ``(method - reference) / (oracle - reference)``, pooled as ``lead``
  (:func:`~evf_rl.evaluation.statistics.share_of_gain`).
- ``ratio``: a plan table's mean final (or mean) error of method over reference, paired over episodes.
- ``value``: one number of a results file, by its dotted key.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from evf_rl.evaluation.results_file import (
    check_same_clips,
    load_evaluation,
    method_label,
    pooled_lead,
    single_psnr_per_clip,
    swap_difference,
    swap_drop_per_clip,
)
from evf_rl.evaluation.statistics import paired_bootstrap_ci, paired_ratio_ci, share_of_gain
from evf_rl.reproduce.spec import ClaimSpec, Spec
from evf_rl.reproduce.steps import Layout
from evf_rl.utils.io import atomic_write_text

__all__ = ["ClaimError", "compute_claims", "format_claim", "headline_table", "spec_reference", "write_claims"]

_EPISODE_KEYS = {"final_error_mm": "final_mm", "mean_error_mm": "mean_mm"}


class ClaimError(ValueError):
    """A claim that cannot be computed: the message names the claim and the evaluation or method missing."""


def _number(x: Any) -> float | None:
    """JSON has no NaN: an undefined bound is ``null``."""
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def _lead(results: list[tuple[dict, str]], p: dict[str, Any]) -> tuple[float, list, int, str]:
    check_same_clips(results)
    pairs = [(r, method_label(r["methods"], p["method"], src), method_label(r["methods"], p["reference"], src), src)
             for r, src in results]
    pooled = pooled_lead(pairs, str(p["horizon"]))["pooled"]
    return pooled.mean, [pooled.ci_low, pooled.ci_high], pooled.n, "dB"


def _share(results: list[tuple[dict, str]], p: dict[str, Any]) -> tuple[float, list, int, str]:
    check_same_clips(results)
    h = str(p["horizon"])
    x, base, oracle = (np.mean([single_psnr_per_clip(r, method_label(r["methods"], p[key], src), h, src)
                                for r, src in results], axis=0)
                       for key in ("method", "reference", "oracle"))
    share = share_of_gain(x, base, oracle)
    return share.share, [share.ci_low, share.ci_high], share.n, "share of the oracle's gain"


def _swap(results: list[tuple[dict, str]], p: dict[str, Any]) -> tuple[float, list, int, str]:
    h = str(p["horizon"])
    if len(results) == 1:  # one training: the drop as evaluate computed it
        (r, src), = results
        drop = swap_difference(r, method_label(r["methods"], p["method"], src), p["against"], h, src)
        return drop["mean"], [drop["ci_low"], drop["ci_high"]], drop["n"], "dB"
    check_same_clips(results)  # several trainings: per-clip drops averaged over them, one paired interval
    drops = np.mean([swap_drop_per_clip(r, method_label((r.get("swap") or {}).get("methods") or {}, p["method"], src),
                                        p["against"], h, src) for r, src in results], axis=0)
    pooled = paired_bootstrap_ci(drops, np.zeros_like(drops))
    return pooled.mean, [pooled.ci_low, pooled.ci_high], pooled.n, "dB"


def _plan_table(results: dict[str, Any], p: dict[str, Any], src: str) -> dict[str, Any]:
    """The one task/split table of a plan's results that ``p`` names (``task``/``split``, or the only one)."""
    tables = [(task, split, entry) for task, splits in (results.get("results") or {}).items()
              for split, entry in splits.items()
              if p.get("task", task) == task and p.get("split", split) == split]
    if len(tables) != 1:
        names = [f"{t}/{s}" for t, splits in (results.get("results") or {}).items() for s in splits]
        raise KeyError(f"{src}: expected one plan table{' of ' + p.get('task', '') if 'task' in p else ''}, found "
                       f"{len(tables)} among {names} (give task: and split:)")
    return tables[0][2]


def _ratio(results: list[tuple[dict, str]], p: dict[str, Any]) -> tuple[float, list, int, str]:
    (r, src), = results
    rows = _plan_table(r, p, src)["methods"]
    key = _EPISODE_KEYS[p["metric"]]
    a, b = ([e[key] for e in rows[method_label(rows, p[role], src)]["episodes"]] for role in ("method", "reference"))
    if len(a) != len(b):
        raise KeyError(f"{src}: {p['method']!r} ran {len(a)} episodes, {p['reference']!r} {len(b)}: not paired")
    ratio, lo, hi = paired_ratio_ci(a, b)
    return ratio, [lo, hi], len(a), "ratio"


def _value(results: list[tuple[dict, str]], p: dict[str, Any]) -> tuple[float, list, int | None, str]:
    (r, src), = results
    node: Any = r
    for part in p["key"].split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            raise KeyError(f"{src}: no {p['key']!r} (stopped at {part!r})")
    if isinstance(node, dict) and "mean" in node:  # a paired difference: its interval too
        return node["mean"], [node.get("ci_low"), node.get("ci_high")], node.get("n"), p.get("unit", "")
    if not isinstance(node, (int, float)) or isinstance(node, bool):
        raise KeyError(f"{src}: {p['key']!r} is not a number ({type(node).__name__})")
    return float(node), [None, None], None, p.get("unit", "")


_KINDS = {"lead": _lead, "share": _share, "swap": _swap, "ratio": _ratio, "value": _value}


def spec_reference(spec: Spec, root: Path) -> str:
    """How claims name their spec: its path relative to ``root`` (``experiments/NAME.yaml``) when under it."""
    try:
        return str(spec.path.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(spec.path)


def _compute(claim: ClaimSpec, spec: Spec, layout: Layout) -> tuple[float, list, int | None, str]:
    results = []
    for name in claim.evaluations:
        out = layout.results(spec.name) / name
        try:
            results.append((load_evaluation(out), str(out)))
        except FileNotFoundError:
            raise ClaimError(f"claim {claim.name}: evaluation {name} has no results ({out}/results.json): run "
                             f"step eval:{name} first") from None
    try:
        return _KINDS[claim.kind](results, claim.params)
    except (KeyError, ValueError) as err:
        raise ClaimError(f"claim {claim.name}: {err.args[0] if err.args else err}") from None


def compute_claims(spec: Spec, layout: Layout) -> dict[str, dict[str, Any]]:
    """Every claim of ``spec`` from its evaluations in ``layout``: ``{name: {value, ci, n, unit, what, spec}}``.

    Raises:
        ClaimError: an evaluation without results, a method or reference it does not have, clips that
            differ between pooled evaluations; the message names the claim.
    """
    ref = spec_reference(spec, layout.root)
    out = {}
    for name, claim in spec.claims.items():
        value, ci, n, unit = _compute(claim, spec, layout)
        out[name] = {"value": _number(value), "ci": [_number(x) for x in ci], "n": None if n is None else int(n),
                     "unit": unit, "what": claim.what, "spec": ref}
    return out


def write_claims(spec: Spec, layout: Layout, claims: dict[str, dict[str, Any]]) -> tuple[Path, Path]:
    """Writes ``results/SPEC/claims.json`` and merges the claims into ``results/headline.json`` (both
    atomically, keys sorted): the spec's earlier claims there are replaced, the other specs' kept.

    Returns:
        The two paths.

    Raises:
        ClaimError: a claim named like another spec's claim in the headline file.
    """
    ref = spec_reference(spec, layout.root)
    headline_path = layout.root / "results" / "headline.json"
    try:
        headline = json.loads(headline_path.read_text())
    except FileNotFoundError:
        headline = {}
    clashes = sorted(n for n in claims if n in headline and headline[n].get("spec") != ref)
    if clashes:
        raise ClaimError(f"claim {clashes[0]} of {ref} is already in {headline_path} from "
                         f"{headline[clashes[0]].get('spec')}: rename one")
    merged = {n: c for n, c in headline.items() if c.get("spec") != ref} | claims
    claims_path = layout.results(spec.name) / "claims.json"
    atomic_write_text(claims_path, json.dumps(claims, indent=2, sort_keys=True) + "\n")
    atomic_write_text(headline_path, json.dumps(merged, indent=2, sort_keys=True) + "\n")
    return claims_path, headline_path


def format_claim(claim: dict[str, Any]) -> str:
    """A claim as the README prints it: the value and its 95 % interval with signs for differences,
    ratios as ``0.51x [0.17, 0.88]``, plain values without an interval.

    Examples:
        >>> format_claim({"value": 0.3612, "ci": [0.11, 0.63], "unit": "dB"})
        '+0.36 [+0.11, +0.63] dB'
        >>> format_claim({"value": 0.51, "ci": [0.17, 0.88], "unit": "ratio"})
        '0.51x [0.17, 0.88]'
        >>> format_claim({"value": 28.31, "ci": [None, None], "unit": "dB"})
        '28.31 dB'
    """
    value, (lo, hi), unit = claim["value"], claim["ci"], claim.get("unit", "")
    if value is None:
        return "n/a"
    if unit in ("x", "ratio"):
        return f"{value:.2f}x" + ("" if lo is None else f" [{lo:.2f}, {hi:.2f}]")
    if unit == "share of the oracle's gain":
        return f"{value:.2f}" + ("" if lo is None else f" [{lo:.2f}, {hi:.2f}]") + " of the oracle's gain"
    if lo is None:
        return f"{value:.2f}" + (f" {unit}" if unit else "")
    return f"{value:+.2f} [{lo:+.2f}, {hi:+.2f}]" + (f" {unit}" if unit else "")


def headline_table(headline: dict[str, dict[str, Any]], names: list[str] | None = None) -> str:
    """The Markdown table of ``results/headline.json`` (every claim, or ``names`` in that order) that the
    README carries: one row per claim with its name, what it measures, the figure and n."""
    rows = ["| claim | what | value [95 % CI] | n |", "|---|---|---|---|"]
    for name in names or sorted(headline):
        c = headline[name]
        rows.append(f"| `{name}` | {c['what']} | {format_claim(c)} | {c['n'] if c['n'] is not None else '-'} |")
    return "\n".join(rows)
