"""Where along the rollout does a method lead another: on the first predicted frames, or later?

``evf-rl evaluate`` keeps each clip's single-sample value at every predicted frame
(``per_clip/<metric>/single_per_step``). This script pairs two methods of one evaluation over those
values, clip by clip, in the windows that ``evaluate`` reports (the first frame alone, then the
frames up to each horizon: ``1``, ``2-10``, ``11-20``), and over each horizon's frames (``1-10``,
``1-20``: ``evaluate``'s 2 + 10 and 2 + 20 figures), with 95 % paired-bootstrap intervals.

A lead that the hidden properties cause should grow with the frames, as the object's motion
accumulates; a lead on the first frame, where little has moved yet, comes from elsewhere (e.g. a
sharper first prediction). Comparing the oracle with its control (``evf-rl train --model oracle
--oracle-properties constant``, the same recipe with c = 0) tells the two apart: ``--method
"oracle (oracle-twin-cpu)" --reference "oracle (oracle-twin-const-cpu)"``.

Usage: ``python experiments/lead_by_frame.py --results results/prediction-control --method A
[B ...] --reference R``. The last line is ``lead_first=<dB> lead_last=<dB> ci_last=<low>,<high>``:
the first method's lead on the first frame and in the last window (PSNR).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from evf_rl.evaluation.results_file import frame_windows, load_evaluation
from evf_rl.evaluation.statistics import paired_bootstrap_ci


def _per_step(results: dict, method: str, metric: str) -> np.ndarray:
    """``[clips, K]``: the method's single-sample value at every predicted frame of every clip."""
    methods = results["methods"]
    if method not in methods:
        raise ValueError(f"method {method!r} is not in this evaluation (it has {list(methods)})")
    try:
        rows = methods[method]["per_clip"][metric]["single_per_step"]
    except KeyError:
        raise ValueError(f"{method!r} has no per-frame {metric} values: evaluate it again with this version of "
                         "evf-rl (older results keep only the means over frames)") from None
    return np.asarray([[np.nan if v is None else v for v in row] for row in rows], dtype=float)


def lead_by_frame(results: dict, method: str, reference: str, *, metric: str = "psnr") -> list[dict]:
    """One row per window, ``{"frames": "2-10", "diff": PairedDifference}`` of ``method - reference``, then one
    per horizon over all its frames (``"1-10"``, with ``"horizon": True``: ``evaluate``'s 2 + 10 figure)."""
    a, b = _per_step(results, method, metric), _per_step(results, reference, metric)
    horizons = tuple(int(h) for h in results["protocol"]["horizons"])
    if a.shape != b.shape or a.shape[1] != horizons[-1]:
        raise ValueError(f"{method!r} and {reference!r}: per-frame values of shapes {a.shape} and {b.shape}, "
                         f"expected [clips, {horizons[-1]}] each")
    def row(lo: int, hi: int, **extra) -> dict:
        return {"frames": f"{lo}-{hi}" if lo < hi else str(lo),
                "diff": paired_bootstrap_ci(a[:, lo - 1: hi].mean(1), b[:, lo - 1: hi].mean(1)), **extra}

    return [row(lo, hi) for lo, hi in frame_windows(horizons)] + [row(1, h, horizon=True) for h in horizons]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, required=True, help="an evf-rl evaluate --out directory")
    p.add_argument("--method", nargs="+", required=True, help="the method(s) whose lead is measured")
    p.add_argument("--reference", required=True, help="the method the leads are measured against")
    p.add_argument("--metric", default="psnr", choices=("psnr", "ssim", "lpips"))
    args = p.parse_args(argv)
    results = load_evaluation(args.results)
    unit = " dB" if args.metric == "psnr" else ""
    print(f"{args.results}: single-sample {args.metric} per clip, mean over the frames of each window; "
          f"95 % paired-bootstrap CI over clips")
    first = None
    for method in args.method:
        rows = lead_by_frame(results, method, args.reference, metric=args.metric)
        first = first or rows
        for row in rows:
            d = row["diff"]
            print(f"{method} − {args.reference}, frames {row['frames']:>5}: {d.mean:+.2f}{unit} "
                  f"[{d.ci_low:+.2f}, {d.ci_high:+.2f}]  n={d.n}")
    windows = [row for row in first if not row.get("horizon")]
    head, last = windows[0]["diff"], windows[-1]["diff"]
    print(f"lead_first={head.mean:.3f} lead_last={last.mean:.3f} ci_last={last.ci_low:.3f},{last.ci_high:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
