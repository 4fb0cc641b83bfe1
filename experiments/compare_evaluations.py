"""Did a change to training move a method, or a method's lead, beyond clip noise?

``evf-rl evaluate`` pairs methods within one evaluation (oracle − SAVP on the same clips). This
script pairs two evaluations on the same clips: a control (``--before``, e.g. two runs trained on
for 1,000 steps at the preset's rate) and a variant (``--after``, the same runs trained on at a
tenth of the rate). Per horizon it prints, over the clips, with 95 % paired-bootstrap intervals:

* each method's change, ``after − before`` of its single-sample PSNR;
* the change of each method's lead over ``--reference``:
  ``(method − reference)_after − (method − reference)_before``.

The interval holds the clips' noise only. It does not hold the spread between two trainings of the
same configuration, which only more trainings measure.

Usage: ``python experiments/compare_evaluations.py --before results/prediction-interaction-5k --after
results/prediction-interaction-lr1e-4``. Both must score the same clips (the same ``--seed``,
``--split``, ``--clips-per-object`` and data); a difference is named. The last line is
``lead_change=<dB, first method and horizon> ci_low=<dB> ci_high=<dB>``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evf_rl.evaluation.results_file import clip_difference, load_evaluation, single_psnr_per_clip
from evf_rl.evaluation.statistics import paired_bootstrap_ci


def compare(before: dict, after: dict, *, reference: str, methods: list[str] | None = None,
            names: tuple[str, str] = ("before", "after")) -> list[dict]:
    """The rows printed: per horizon and method, the change and the change of the lead (with CIs).

    Raises:
        ValueError: the two evaluations score different clips, or share no horizon or method.
    """
    where = clip_difference(before["clips"], after["clips"])
    if where is not None:
        raise ValueError(f"{names[0]} and {names[1]} score different clips ({where}): evaluate both with the "
                         "same data, split, seed and clips per object")
    shared = [m for m in before["methods"] if m in after["methods"]]
    if reference not in shared:
        raise ValueError(f"--reference {reference!r} is not in both evaluations (they share {shared})")
    methods = methods or [m for m in shared if m != reference]
    missing = [m for m in methods if m not in shared]
    if missing or not methods:
        raise ValueError(f"methods {missing or 'besides the reference'} are not in both evaluations (they share {shared})")
    horizons = [h for h in before["methods"][reference]["horizons"] if h in after["methods"][reference]["horizons"]]
    if not horizons:
        raise ValueError(f"{names[0]} and {names[1]} share no horizon")
    def both(m: str, h: str) -> tuple[np.ndarray, np.ndarray]:  # the method's per-clip PSNR before and after
        return single_psnr_per_clip(before, m, h, names[0]), single_psnr_per_clip(after, m, h, names[1])

    rows = []
    for h in horizons:
        ref_b, ref_a = both(reference, h)
        rows.append({"horizon": h, "what": f"{reference}: after − before", "diff": paired_bootstrap_ci(ref_a, ref_b)})
        for m in methods:
            m_b, m_a = both(m, h)
            rows.append({"horizon": h, "what": f"{m}: after − before", "diff": paired_bootstrap_ci(m_a, m_b)})
            rows.append({"horizon": h, "what": f"lead of {m} over {reference}: after − before",
                         "diff": paired_bootstrap_ci(m_a - ref_a, m_b - ref_b), "lead": m})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--before", type=Path, required=True, help="the control: an evf-rl evaluate --out directory")
    p.add_argument("--after", type=Path, required=True, help="the variant, scored on the same clips")
    p.add_argument("--reference", default="SAVP", help="the method the leads are measured against")
    p.add_argument("--methods", nargs="+", default=None, help="default: every other method in both")
    args = p.parse_args(argv)
    rows = compare(load_evaluation(args.before), load_evaluation(args.after), reference=args.reference, methods=args.methods,
                   names=(str(args.before), str(args.after)))
    print(f"before: {args.before}\nafter:  {args.after}\n"
          "single-sample PSNR per clip, mean over the predicted frames; 95 % paired-bootstrap CI over clips")
    for row in rows:
        d = row["diff"]
        print(f"2 + {row['horizon']:>2}  {row['what']:<40} {d.mean:+.2f} dB [{d.ci_low:+.2f}, {d.ci_high:+.2f}]  n={d.n}")
    first = next(r for r in rows if "lead" in r)["diff"]
    print(f"lead_change={first.mean:.3f} ci_low={first.ci_low:.3f} ci_high={first.ci_high:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
