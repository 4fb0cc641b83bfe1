"""Did a change to the planner move a method's control error, or its ratio to SAVP, beyond episode noise?

``evf-rl plan`` pairs methods within one call's episodes (EVF's mean error / SAVP's on the same
starts and goals). This script pairs two ``evf-rl plan`` outputs of the same episodes: a control
(``--before``, e.g. the paper's pixel cost) and a variant (``--after``, the same models planning with
``--cost moments``). For every method in both, with 95 % paired-bootstrap intervals over the
episodes (the same resampled episodes for every figure):

* its mean final error before and after and the change ``after − before`` (mm);
* its mean error over ``--reference``'s (SAVP) before and after, and the change of that ratio.

Usage: ``python experiments/compare_control.py --before results/control-twin --after
results/control-moments``. Both must hold the same episodes (seeds, objects, start and goal poses);
a difference is named. The last line is ``ratio_change=<the change of the first learned method's
ratio to the reference, in table order (EVF before the oracle)> ci_low=<> ci_high=<> method=<label>``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from evf_rl.evaluation.results_file import load_plan_table

TABLE_ORDER = ("no-motion", "SAVP", "EVF", "oracle", "simulator")  # evf-rl plan's row order (numpy only: a quick start)


def _episode_keys(method: dict) -> list[tuple]:
    return [(e["seed"], e["object_id"], tuple(round(x, 6) for x in e["start_pose"]),
             tuple(round(x, 6) for x in e["goal_pose"])) for e in method["episodes"]]


def _finals(entry: dict, label: str) -> np.ndarray:
    return np.array([e["final_mm"] for e in entry["methods"][label]["episodes"]], np.float64)


def compare(before: dict, after: dict, *, reference: str = "SAVP", num_resamples: int = 10000,
            seed: int = 0) -> tuple[list[dict], int]:
    """Per method in both: the means, the paired change and the change of the ratio to ``reference``."""
    order = {m: i for i, m in enumerate(TABLE_ORDER)}
    shared = sorted((m for m in before["methods"] if m in after["methods"]),
                    key=lambda m: (order.get(m.split(" ")[0], len(order)), m))
    if reference not in shared:
        raise ValueError(f"the reference {reference!r} must be in both (before: {sorted(before['methods'])}; "
                         f"after: {sorted(after['methods'])})")
    keys = _episode_keys(before["methods"][reference])
    for label in shared:
        for name, entry in (("before", before), ("after", after)):
            got = _episode_keys(entry["methods"][label])
            if got != keys:
                first = next((i for i, (a, b) in enumerate(zip(keys, got)) if a != b), min(len(keys), len(got)))
                raise ValueError(f"{label} in --{name} ran other episodes than {reference} in --before "
                                 f"(episode {first}: {got[first] if first < len(got) else 'missing'} against "
                                 f"{keys[first] if first < len(keys) else 'missing'})")
    n = len(keys)
    idx = np.random.default_rng(seed).integers(0, n, size=(num_resamples, n))
    ref_b, ref_a = _finals(before, reference), _finals(after, reference)
    rows = []
    for label in shared:
        b, a = _finals(before, label), _finals(after, label)
        mb, ma = b[idx].mean(1), a[idx].mean(1)
        row = {"method": label, "n": n, "before": b.mean(), "after": a.mean(), "change": a.mean() - b.mean(),
               "change_ci": np.quantile(ma - mb, [0.025, 0.975]).tolist()}
        if label != reference:
            rb, ra = ref_b[idx].mean(1), ref_a[idx].mean(1)
            ok = (rb > 0) & (ra > 0)
            r_b, r_a = mb[ok] / rb[ok], ma[ok] / ra[ok]
            row.update(ratio_before=b.mean() / ref_b.mean() if ref_b.mean() > 0 else math.nan,
                       ratio_after=a.mean() / ref_a.mean() if ref_a.mean() > 0 else math.nan,
                       ratio_before_ci=np.quantile(r_b, [0.025, 0.975]).tolist(),
                       ratio_after_ci=np.quantile(r_a, [0.025, 0.975]).tolist(),
                       ratio_change_ci=np.quantile(r_a - r_b, [0.025, 0.975]).tolist())
            row["ratio_change"] = row["ratio_after"] - row["ratio_before"]
        rows.append(row)
    return rows, n


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", type=Path, required=True, help="evf-rl plan --out of the control")
    p.add_argument("--after", type=Path, required=True, help="evf-rl plan --out of the variant")
    p.add_argument("--reference", default="SAVP", help="the method the ratios divide by")
    p.add_argument("--task", default="reposition", choices=["reposition", "track"])
    p.add_argument("--split", default="unseen", choices=["seen", "unseen"])
    args = p.parse_args(argv)
    before, after = (load_plan_table(d, task=args.task, split=args.split) for d in (args.before, args.after))
    rows, n = compare(before, after, reference=args.reference)
    print(f"{args.task}/{args.split}, {n} episodes; before: {args.before} (cost "
          f"{before['settings'].get('cost', 'pixel')}), after: {args.after} (cost {after['settings'].get('cost', 'pixel')})")
    print("final error in mm; 95 % paired-bootstrap intervals over the episodes (10000 resamples)")
    print(f"| method | before | after | after − before | / {args.reference}, before | / {args.reference}, after "
          f"| change of the ratio |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        c = r["change_ci"]
        cells = [r["method"], f"{r['before']:.1f}", f"{r['after']:.1f}", f"{r['change']:+.1f} [{c[0]:+.1f}, {c[1]:+.1f}]"]
        if "ratio_change" in r:
            rb, ra, rc = r["ratio_before_ci"], r["ratio_after_ci"], r["ratio_change_ci"]
            cells += [f"{r['ratio_before']:.2f} [{rb[0]:.2f}, {rb[1]:.2f}]", f"{r['ratio_after']:.2f} [{ra[0]:.2f}, "
                      f"{ra[1]:.2f}]", f"{r['ratio_change']:+.2f} [{rc[0]:+.2f}, {rc[1]:+.2f}]"]
        else:
            cells += ["1", "1", "–"]
        print("| " + " | ".join(cells) + " |")
    learned = [r for r in rows if "ratio_change" in r and r["method"] not in ("no-motion", "simulator")]
    head = learned[0] if learned else next((r for r in rows if "ratio_change" in r), None)
    if head is None:
        raise SystemExit(f"no method besides the reference {args.reference!r} in both")
    print(f"ratio_change={head['ratio_change']:+.3f} ci_low={head['ratio_change_ci'][0]:+.3f} "
          f"ci_high={head['ratio_change_ci'][1]:+.3f} method={head['method'].replace(' ', '_')}")


if __name__ == "__main__":
    main()
