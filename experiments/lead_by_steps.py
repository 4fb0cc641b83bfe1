"""How does a method's lead over its reference change as the trainings go on?

A configuration trained to several step counts (copies of the run kept along the way, each scored by
``evf-rl evaluate``), once or with several seeds, gives one evaluation per training and checkpoint.
This script takes them (``--point TRAINING STEPS DIR``, e.g. ``--point seed0 4000
results/prediction-ngf16-ema/averaged-at4000``) and prints, per horizon and per step count,
single-sample PSNR:

* each training's lead (``--method`` minus ``--reference``, default oracle − SAVP), mean over the
  clips with its 95 % paired-bootstrap interval;
* where several trainings were scored at that step count, the pooled lead: per clip, the method's
  PSNR averaged over the trainings minus the reference's, with its 95 % paired-bootstrap interval over
  the clips (it holds the clips' noise only), and the s.d. between the trainings' leads.

With ``--out FILE.png`` it draws the leads against the steps, one panel per horizon, with the
intervals and a dashed line at ``--target`` (default 1 dB, the oracle's gate).

Usage: ``python experiments/lead_by_steps.py --point seed0 4000 DIR_A --point seed0 8000 DIR_B --point
seed1 4000 DIR_C ... --out results/lead_by_steps.png``. The evaluations pooled at one step count must
score the same clips; a difference is named. The last line is ``lead_last=<dB> ci_low=<dB>
ci_high=<dB> steps=<the largest step count> trainings=<n>``: the lead at the largest step count over
the first horizon, pooled over the trainings scored there.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from evf_rl.utils.io import atomic_write
from evf_rl.evaluation.results_file import check_same_clips, load_evaluation, pooled_lead


def lead_by_steps(points: list[tuple[str, int, dict, str]], method: str = "oracle",
                  reference: str = "SAVP") -> list[dict]:
    """One row per horizon and step count, in that order.

    Args:
        points: ``(training, steps, evaluation results, source name)``, one per scored checkpoint.
        method, reference: the labels of the two rows of every evaluation.

    Returns:
        ``{"horizon", "steps", "each": {training: PairedDifference}, "pooled": PairedDifference,
        "sd_between": float | nan}``; with one training at a step count ``pooled`` is its lead and the
        s.d. is NaN.

    Raises:
        ValueError: no points, one training scored twice at a step count, evaluations pooled at one
            step count that score other clips, or no horizon common to all.
        KeyError: a method or horizon missing from an evaluation (named).
    """
    if not points:
        raise ValueError("lead_by_steps: no evaluations (--point TRAINING STEPS DIR)")
    by_steps: dict[int, list[tuple[str, dict, str]]] = defaultdict(list)
    for training, steps, results, name in points:
        if any(t == training for t, _, _ in by_steps[steps]):
            raise ValueError(f"{name}: training {training!r} is already scored at {steps} steps")
        by_steps[steps].append((training, results, name))
    for steps, group in by_steps.items():
        check_same_clips([(r, n) for _, r, n in group], note=f" (both at {steps} steps)")
    for _, _, results, name in points:
        for m in (method, reference):
            if m not in results["methods"]:
                raise KeyError(f"{name}: no {m!r} row (its methods: {sorted(results['methods'])})")
    horizons = [h for h in points[0][2]["methods"][method]["horizons"]
                if all(h in r["methods"][m]["horizons"] for _, _, r, _ in points for m in (method, reference))]
    if not horizons:
        raise ValueError("lead_by_steps: the evaluations share no horizon")
    rows = []
    for h in horizons:
        for steps in sorted(by_steps):
            group = by_steps[steps]
            lead = pooled_lead([(r, method, reference, n) for _, r, n in group], h)
            rows.append({"horizon": h, "steps": steps, "each": {t: e for (t, _, _), e in zip(group, lead["each"])},
                         "pooled": lead["pooled"], "sd_between": lead["sd_between"]})
    return rows


def plot_lead_by_steps(rows: list[dict], out: Path, *, label: str, target: float | None = 1.0) -> None:
    """Leads against steps, a panel per horizon: each training's (thin) and the pooled (thick, when there are
    several trainings), with 95 % intervals, and a dashed line at ``target``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    horizons = list(dict.fromkeys(r["horizon"] for r in rows))
    trainings = list(dict.fromkeys(t for r in rows for t in r["each"]))
    steps = [r["steps"] for r in rows]
    shift = 0.01 * max(max(steps) - min(steps), 1000)  # trainings drawn side by side at each step count
    fig, axes = plt.subplots(1, len(horizons), figsize=(5.2 * len(horizons), 4.0), squeeze=False, sharey=True)
    for ax, h in zip(axes[0], horizons):
        hr = [r for r in rows if r["horizon"] == h]
        for k, t in enumerate(trainings):
            pts = [(r["steps"], r["each"][t]) for r in hr if t in r["each"]]
            x = np.array([s for s, _ in pts], float) + (k - (len(trainings) - 1) / 2) * shift
            y = np.array([d.mean for _, d in pts])
            err = np.array([[d.mean - d.ci_low for _, d in pts], [d.ci_high - d.mean for _, d in pts]])
            ax.errorbar(x, y, yerr=err, marker="o", ms=4, lw=1, capsize=3, alpha=0.7, label=t)
        pooled = [r for r in hr if len(r["each"]) > 1]
        if pooled:
            d = [r["pooled"] for r in pooled]
            ax.errorbar([r["steps"] for r in pooled], [p.mean for p in d],
                        yerr=[[p.mean - p.ci_low for p in d], [p.ci_high - p.mean for p in d]],
                        color="black", marker="s", ms=6, lw=2.2, capsize=4, label="pooled")
        if target is not None:
            ax.axhline(target, color="tab:red", ls="--", lw=1, label=f"{target:g} dB")
        ax.axhline(0.0, color="grey", lw=0.6)
        ax.set_title(f"2 + {h} frames")
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f"{label} (dB, single sample, 95 % CI)")
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    atomic_write(out, lambda f: fig.savefig(f, dpi=110, format="png"), binary=True)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--point", nargs=3, action="append", required=True, metavar=("TRAINING", "STEPS", "DIR"),
                   help="a training's name, its step count and the evf-rl evaluate --out directory that scored it")
    p.add_argument("--method", default="oracle")
    p.add_argument("--reference", default="SAVP")
    p.add_argument("--out", type=Path, help="also draw the leads against the steps into this PNG")
    p.add_argument("--target", type=float, default=1.0, help="a dashed line at this lead (dB) in the plot")
    args = p.parse_args(argv)
    try:
        points = []
        for training, steps, d in args.point:
            if not steps.isdigit():
                raise ValueError(f"--point {training} {steps} {d}: STEPS must be a whole number of steps")
            points.append((training, int(steps), load_evaluation(d), d))
        rows = lead_by_steps(points, args.method, args.reference)
    except (FileNotFoundError, KeyError, ValueError) as err:
        raise SystemExit(str(err).strip('"')) from None
    label = f"{args.method} − {args.reference}"
    print(f"{label}: single-sample PSNR per clip, mean over the predicted frames; 95 % paired-bootstrap CIs over "
          "the clips (they hold the clips' noise only)")
    for r in rows:
        each = "  ".join(f"{t} {d.mean:+.2f} [{d.ci_low:+.2f}, {d.ci_high:+.2f}]" for t, d in r["each"].items())
        line = f"2 + {r['horizon']}  {r['steps']:>6} steps  {each}"
        if len(r["each"]) > 1:
            d = r["pooled"]
            line += f"  | pooled {d.mean:+.2f} [{d.ci_low:+.2f}, {d.ci_high:+.2f}], s.d. {r['sd_between']:.2f}"
        print(line)
    if args.out is not None:
        plot_lead_by_steps(rows, args.out, label=label, target=args.target)
        print(f"wrote {args.out}")
    last = [r for r in rows if r["horizon"] == rows[0]["horizon"]][-1]
    d = last["pooled"]
    print(f"lead_last={d.mean:.3f} ci_low={d.ci_low:.3f} ci_high={d.ci_high:.3f} steps={last['steps']} "
          f"trainings={len(last['each'])}")


if __name__ == "__main__":
    main()
