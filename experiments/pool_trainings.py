"""Over several trainings of each model, how far does a method lead its reference?

One ``evf-rl evaluate`` pairs one training of a method with one training of its reference (oracle −
SAVP on the same clips). Two trainings of the same configuration can differ by as much as a lever,
so a lead read off one pair says little about the configuration. This script takes several such
evaluations of the same clips, each naming its method and reference row (``--pair DIR METHOD
REFERENCE``; e.g. one evaluation per seed), and prints per horizon, single-sample PSNR:

* each pair's lead, mean over the clips with its 95 % paired-bootstrap interval;
* the pooled lead: per clip, the method's PSNR averaged over the trainings minus the reference's, with
  its 95 % paired-bootstrap interval over the clips (it holds the clips' noise only);
* the spread between trainings: the smallest and largest lead and their standard deviation (ddof 1);
* with ``--share-of LABEL`` (e.g. ``oracle``, a row of every evaluation): the pooled method's share of
  LABEL's pooled gain over the reference, with its 95 % interval over the clips.

Usage: ``python experiments/pool_trainings.py --pair results/prediction-ema-r2/evf-averaged-at4000
oracle SAVP --pair results/prediction-ema-r2/averaged-s1-at4000 oracle "SAVP (savp-ema-cpu-s1-r2/ema)"``.
All evaluations must score the same clips; a difference is named. The last line is
``pooled_lead=<dB, first horizon> ci_low=<dB> ci_high=<dB> sd_between=<dB> trainings=<n>``.
"""

from __future__ import annotations

import argparse

import numpy as np

from evf_rl.evaluation.results_file import check_same_clips, load_evaluation, pooled_lead, single_psnr_per_clip
from evf_rl.evaluation.statistics import share_of_gain


def pool(pairs: list[tuple[dict, str, str, str]], share_of: str | None = None) -> list[dict]:
    """Per horizon: each pair's lead, the pooled lead and the spread between trainings (and, with
    ``share_of``, the pooled method's share of that row's pooled gain over the reference).

    Args:
        pairs: ``(evaluation results, method label, reference label, source name)``, one per training.
        share_of: the label of a row of every evaluation, e.g. ``"oracle"``.

    Raises:
        ValueError: fewer than two pairs, the evaluations score other clips, or share no horizon.
    """
    if len(pairs) < 2:
        raise ValueError(f"pool: expected at least two trainings (--pair), got {len(pairs)}")
    check_same_clips([(r, n) for r, _, _, n in pairs])
    first = pairs[0][0]
    horizons = [h for h in first["methods"][pairs[0][1]]["horizons"]
                if all(h in r["methods"].get(m, {}).get("horizons", {}) for r, m, _, _ in pairs)]
    if not horizons:
        raise ValueError("pool: the evaluations share no horizon")
    rows = []
    for h in horizons:
        lead = pooled_lead(pairs, h)
        leads = np.array([e.mean for e in lead["each"]])
        row = {"horizon": h, "each": lead["each"], "pooled": lead["pooled"], "sd_between": lead["sd_between"],
               "min": float(leads.min()), "max": float(leads.max())}
        if share_of is not None:
            bound = np.stack([single_psnr_per_clip(r, share_of, h, n) for r, _, _, n in pairs])
            row["share"] = share_of_gain(lead["method"].mean(0), lead["reference"].mean(0), bound.mean(0))
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pair", nargs=3, action="append", required=True, metavar=("DIR", "METHOD", "REFERENCE"),
                   help="an evf-rl evaluate --out directory and the labels of its method and reference rows")
    p.add_argument("--share-of", metavar="LABEL", help="also the pooled share of this row's gain (e.g. oracle)")
    args = p.parse_args(argv)
    try:
        pairs = [(load_evaluation(d), method, reference, d) for d, method, reference in args.pair]
        rows = pool(pairs, share_of=args.share_of)
    except (FileNotFoundError, KeyError, ValueError) as err:
        raise SystemExit(str(err).strip('"')) from None
    print(f"{len(pairs)} trainings; single-sample PSNR per clip, mean over the predicted frames; "
          "95 % paired-bootstrap CIs over the clips (they hold the clips' noise only)")
    for row in rows:
        frames = f"2 + {row['horizon']}"
        for (_, m, ref, name), e in zip(pairs, row["each"]):
            print(f"{frames}  {m} - {ref} ({name}): {e.mean:+.2f} dB [{e.ci_low:+.2f}, {e.ci_high:+.2f}]")
        d = row["pooled"]
        print(f"{frames}  pooled over the trainings: {d.mean:+.2f} dB [{d.ci_low:+.2f}, {d.ci_high:+.2f}]; between "
              f"trainings {row['min']:+.2f} to {row['max']:+.2f} dB, s.d. {row['sd_between']:.2f}")
        if "share" in row:
            g = row["share"]
            print(f"{frames}  pooled share of {args.share_of}'s pooled gain ({g.oracle_gain:+.2f} dB): "
                  f"{g.share:.2f} [{g.ci_low:.2f}, {g.ci_high:.2f}]")
    r = rows[0]
    print(f"pooled_lead={r['pooled'].mean:.3f} ci_low={r['pooled'].ci_low:.3f} ci_high={r['pooled'].ci_high:.3f} "
          f"sd_between={r['sd_between']:.3f} trainings={len(pairs)}")


if __name__ == "__main__":
    main()
