"""Pairs two methods of one ``evf-rl plan`` table, episode by episode: is one's control error lower?

``evf-rl plan`` pairs every method with SAVP. This script pairs any method with any other of the
same table, e.g. the oracle with its controls (``evf-rl train --model oracle --oracle-properties
constant|pose``, the same recipe without the properties), which tells what the hidden properties are
worth in control. For each ``--method``, with 95 % paired-bootstrap intervals over the episodes (the
same resampled episodes for every figure): both mean final errors, the difference (mm), the ratio of
the means, and the mean distance to the goal after each push.

Several ``--results`` of the same protocol on other episodes (e.g. ``evf-rl plan --seed 1``, the next
20 episodes) are pooled into one set of pairs: their settings must agree and no episode may repeat.

Usage: ``python experiments/pair_control.py --results results/control-moments --method oracle
--reference "oracle (oracle-twin-const-cpu)"``. The last line is ``ratio=<the first method's mean
error / the reference's> ci_low=<> ci_high=<> diff_mm=<>``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evf_rl.evaluation.results_file import load_plan_table
from evf_rl.evaluation.statistics import paired_bootstrap_ci, paired_ratio_ci


def pool(tables: list[dict], names: list[str]) -> dict:
    """One table of the episodes of ``tables`` (each an ``evf-rl plan`` table), method by method.

    The tables must share their settings and hold no episode twice (``(seed, object_id)``); a method
    that not every table ran is left out. ``names`` name the tables in the errors.
    """
    first = tables[0]
    if len(tables) == 1:
        return first
    for table, name in zip(tables[1:], names[1:]):
        if table.get("settings") != first.get("settings"):
            differ = sorted(k for k in {**first["settings"], **table["settings"]}
                            if first["settings"].get(k) != table["settings"].get(k))
            raise ValueError(f"{name}: another protocol than {names[0]} (settings {differ} differ)")
    methods = {}
    for label in first["methods"]:
        if any(label not in t["methods"] for t in tables):
            continue
        methods[label] = {"episodes": [e for t in tables for e in t["methods"][label]["episodes"]]}
        keys = [(e["seed"], e["object_id"]) for e in methods[label]["episodes"]]
        if len(set(keys)) != len(keys):
            raise ValueError(f"{label!r}: an episode (seed, object) stands in more than one of {names}")
    return {**first, "methods": methods}


def _episodes(table: dict, label: str) -> list[dict]:
    if label not in table["methods"]:
        raise ValueError(f"{label!r}: not in the table (it holds {sorted(table['methods'])})")
    return table["methods"][label]["episodes"]


def pair(table: dict, method: str, reference: str) -> dict:
    """``method`` against ``reference`` on the table's episodes (both ran the same ones: one table)."""
    if method == reference:
        raise ValueError(f"{method!r} is paired with itself: name another --reference")
    a, b = _episodes(table, method), _episodes(table, reference)
    if [(e["seed"], e["object_id"]) for e in a] != [(e["seed"], e["object_id"]) for e in b]:
        raise ValueError(f"{method!r} and {reference!r} list other episodes")
    fa, fb = np.array([e["final_mm"] for e in a]), np.array([e["final_mm"] for e in b])
    diff = paired_bootstrap_ci(fa, fb)
    ratio, lo, hi = paired_ratio_ci(fa, fb)
    per_push = {label: _mean_per_push(episodes) for label, episodes in ((method, a), (reference, b))}
    return {"n": len(fa), "mean": float(fa.mean()), "reference_mean": float(fb.mean()), "diff_mm": diff.mean,
            "diff_ci": (diff.ci_low, diff.ci_high), "ratio": ratio, "ratio_ci": (lo, hi), "per_push": per_push}


def _mean_per_push(episodes: list[dict]) -> list[float] | None:
    """The mean distance after each push over ``episodes`` (None where they do not record it)."""
    curves = [e.get("errors_mm") for e in episodes]
    if not curves or any(c is None or len(c) != len(curves[0]) for c in curves):
        return None
    return np.mean(np.array(curves, dtype=float), axis=0).tolist()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", type=Path, nargs="+", required=True,
                   help="an evf-rl plan --out directory (or its results.json); several of other episodes are pooled")
    p.add_argument("--method", nargs="+", required=True, help="the methods' labels in that table")
    p.add_argument("--reference", required=True, help="the label each is paired with")
    p.add_argument("--task", default="reposition", choices=["reposition", "track"])
    p.add_argument("--split", default="unseen", choices=["seen", "unseen"])
    args = p.parse_args(argv)
    names = [str(r) for r in args.results]
    table = pool([load_plan_table(r, task=args.task, split=args.split) for r in args.results], names)
    rows = [(m, pair(table, m, args.reference)) for m in args.method]
    print(f"{' + '.join(names)}: {args.task}/{args.split}, cost {table['settings'].get('cost', 'pixel')}; final error in "
          f"mm, 95 % paired-bootstrap intervals over the episodes")
    for m, r in rows:
        (dl, dh), (rl, rh) = r["diff_ci"], r["ratio_ci"]
        print(f"{m} vs {args.reference} (n={r['n']}): {r['mean']:.1f} against {r['reference_mean']:.1f} mm, "
              f"difference {r['diff_mm']:+.1f} [{dl:+.1f}, {dh:+.1f}] mm, ratio {r['ratio']:.2f} [{rl:.2f}, {rh:.2f}]")
        for label, curve in r["per_push"].items():
            if curve:
                print(f"  after each push, {label}: " + " ".join(f"{x:.1f}" for x in curve))
    first = rows[0][1]
    print(f"ratio={first['ratio']:.3f} ci_low={first['ratio_ci'][0]:.3f} ci_high={first['ratio_ci'][1]:.3f} "
          f"diff_mm={first['diff_mm']:+.2f}")


if __name__ == "__main__":
    main()
