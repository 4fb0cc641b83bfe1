"""The lever table of ``experiments/evf-end-to-end.yaml``: for every EVF row of the given evaluations, its
single-sample PSNR lead over SAVP (paired per clip), its support-swap drops (own - twin, own - random) and its
share of the oracle's gain, over 2 + 10 and 2 + 20 frames, and the final KL(c) and KL(z) of its run's training
log. The last line names the lever the spec's protocol picks: the largest unseen own - twin drop over 2 + 10
(ties broken by the lead over SAVP).

Usage: ``python experiments/lever_table.py results/evf-end-to-end/levers-s0 [more evaluations]``
``--oracle-from results/evf-end-to-end/levers-s0`` names the evaluation whose oracle row the shares use
(its clips must match).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from evf_rl.evaluation.results_file import (
    check_same_clips,
    load_evaluation,
    single_psnr_per_clip,
    swap_difference,
)
from evf_rl.evaluation.statistics import paired_bootstrap_ci, share_of_gain


def _ci(d: dict) -> str:
    return f"{d['mean']:+.2f} [{d['ci_low']:+.2f}, {d['ci_high']:+.2f}]"


def final_scalar(run: Path, name: str, window: int = 10) -> float | None:
    """The mean of the last ``window`` logged values of a training scalar (None if the run did not log it)."""
    path = run / "logs" / "scalars" / "train" / f"{name}.csv"
    if not path.is_file():
        return None
    rows = list(csv.reader(path.open()))[1:]
    return float(np.mean([float(r[-1]) for r in rows[-window:]])) if rows else None


def lever_rows(results: dict, source: str, oracle: np.ndarray | None) -> list[dict]:
    """One row per EVF method of an evaluation: its figures over every horizon."""
    rows = []
    for label, row in results["methods"].items():
        if not label.startswith("EVF"):
            continue
        name = label if "(" in label else f"{label} ({Path(row['run']).parent.name if Path(row['run']).name == 'ema' else Path(row['run']).name})"
        out = {"label": name, "run": row.get("run")}
        for h in results["protocol"]["horizons"]:
            h = str(h)
            x, base = (single_psnr_per_clip(results, m, h, source) for m in (label, "SAVP"))
            lead = paired_bootstrap_ci(x, base)
            out[f"lead_{h}"] = {"mean": lead.mean, "ci_low": lead.ci_low, "ci_high": lead.ci_high}
            for against in ("twin", "random"):
                out[f"{against}_{h}"] = swap_difference(results, label, against, h, source)
            if oracle is not None:
                share = share_of_gain(x, base, oracle[h])
                out[f"share_{h}"] = {"mean": share.share, "ci_low": share.ci_low, "ci_high": share.ci_high}
        rows.append(out)
    return rows


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evaluations", nargs="+", type=Path)
    parser.add_argument("--oracle-from", type=Path, default=None)
    parser.add_argument("--not-levers", nargs="*", default=["evf-two-stage", "evf-sample"],
                        help="rows (by run name) shown but not candidates of the pick: the two-stage bound, the control")
    args = parser.parse_args(argv)
    loaded = [(load_evaluation(p / "results.json"), str(p)) for p in args.evaluations]
    oracle = None
    if args.oracle_from is not None:
        ref = load_evaluation(args.oracle_from / "results.json")
        check_same_clips([*loaded, (ref, str(args.oracle_from))])
        oracle = {str(h): single_psnr_per_clip(ref, "oracle", str(h)) for h in ref["protocol"]["horizons"]}
    rows = [r for res, src in loaded for r in lever_rows(res, src, oracle)]
    lines = ["| EVF | - SAVP, 2 + 10 | - SAVP, 2 + 20 | own - twin, 2 + 10 | own - random, 2 + 10 | "
             "share of the oracle's gain, 2 + 20 | KL(c) | KL(z) per frame |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        run = Path(r["run"]) if r["run"] else None
        run = run.parent if run is not None and run.name == "ema" else run
        kl_c, kl_z = (final_scalar(run, k) if run else None for k in ("kl_context_raw", "kl_z_raw"))
        share = _ci(r["share_20"]) if "share_20" in r else "-"
        lines.append(f"| {r['label']} | {_ci(r['lead_10'])} | {_ci(r['lead_20'])} | {_ci(r['twin_10'])} | "
                     f"{_ci(r['random_10'])} | {share} | {'-' if kl_c is None else f'{kl_c:.3g}'} | "
                     f"{'-' if kl_z is None else f'{kl_z:.2g}'} |")
    levers = [r for r in rows if not any(n in (r["run"] or r["label"]) for n in args.not_levers)]
    if levers:
        best = max(levers, key=lambda r: (r["twin_10"]["mean"], r["lead_10"]["mean"]))
        lines.append(f"protocol pick (largest own - twin drop over 2 + 10): {best['label']}")
    text = "\n".join(lines)
    print(text)
    return text


if __name__ == "__main__":
    main()
