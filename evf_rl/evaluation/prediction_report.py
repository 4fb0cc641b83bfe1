"""The report of ``evf-rl evaluate``: ``results.md`` from the ``results.json`` dict, both written
atomically, and the pictures (curves, prediction GIF, t-SNE).

Pure formatting: every number comes from :func:`evf_rl.evaluation.prediction.evaluate_prediction`'s
results; nothing is computed here but the layout.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from evf_rl.utils.io import atomic_write_text

logger = logging.getLogger(__name__)

__all__ = ["draw_plots", "markdown", "write_results"]

_METRICS = ("psnr", "ssim", "lpips")
_DIGITS = {"psnr": 2, "ssim": 3, "lpips": 3}
_NAMES = {"psnr": "PSNR", "ssim": "SSIM", "lpips": "LPIPS"}


def _ci_cell(d: dict | None, digits: int) -> str:
    if not d or d.get("mean") is None:
        return "n/a"
    lo, hi = d.get("ci_low"), d.get("ci_high")
    if lo is None or hi is None:
        return f"{d['mean']:+.{digits}f}"
    return f"{d['mean']:+.{digits}f} [{lo:+.{digits}f}, {hi:+.{digits}f}]"


def _share_cell(s: dict) -> str:
    if s.get("share") is None:
        return "n/a"
    ci = "" if s.get("ci_low") is None or s.get("ci_high") is None else f" [{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
    return f"{s['share']:.2f}{ci}" + ("" if s.get("stable") else " (oracle gain unresolved)")


def _frame_window_lines(paired: dict[str, Any], metrics: list[str]) -> list[str]:
    """The section of paired differences by predicted frame (empty without ``frame_windows``)."""
    windows = paired.get("frame_windows") or {}
    if not windows:
        return []
    lines = ["", f"## Paired differences to {paired['reference']} by predicted frame (single sample)", "",
             "Where along the rollout a method gains: per-clip differences of the mean over these predicted "
             "frames, with the same paired interval (every frame: paired_per_frame.png).", "",
             "| comparison | metric | " + " | ".join(f"frame {w}" if "-" not in w else f"frames {w}"
                                                     for w in windows) + " |",
             "|---|---|" + "---|" * len(windows)]
    first = next(iter(windows.values()))
    for cmp in next(iter(first.values()), {}):
        for k in metrics:
            lines.append("| " + " | ".join([cmp, _NAMES[k]] + [_ci_cell(windows[w][k][cmp], _DIGITS[k])
                                                              for w in windows]) + " |")
    return lines


def markdown(results: dict[str, Any]) -> str:
    """``results.md`` for a results dict of ``evaluate_prediction``: the best-of-N table, the single sample
    and the mean over N, the paired differences (by horizon and by predicted frame), the support swap,
    retrieval and the notes."""
    p = results["protocol"]
    metrics = p.get("metrics", list(_METRICS))
    horizons = [str(h) for h in p.get("horizons", [p["horizon"]])]
    paired = results.get("paired") or {}
    lines = _best_of_n_lines(results, p)
    lines += _unselected_lines(results, p, metrics, horizons)
    lines += _paired_lines(paired, p, metrics, horizons)
    lines += _frame_window_lines(paired, metrics)
    lines += _swap_lines(results.get("swap") or {}, p, metrics, horizons)
    for label, r in (results.get("retrieval") or {}).items():
        if isinstance(r, dict) and "same_object" in r:
            lines += ["", f"Retrieval ({label}, {r['num_queries']} queries): same object {r['same_object']:.2f} "
                      f"(chance {r['chance_same_object']:.2f}), same family {r['same_family']:.2f} "
                      f"(chance {r['chance_same_family']:.2f})."]
    if results["notes"]:
        lines += ["", "Notes:", *[f"- {n}" for n in results["notes"]]]
    return "\n".join(lines) + "\n"


def _cell(d: dict, key: str, digits: int) -> str:
    """``mean ± s.e.`` of ``d[key]`` (``d[key + "_se"]``), ``n/a`` without a value."""
    v, se = d.get(key), d.get(f"{key}_se")
    if v is None:
        return "n/a"
    return f"{v:.{digits}f} ± {se:.{digits}f}" if se is not None else f"{v:.{digits}f}"


def _best_of_n_lines(results: dict[str, Any], p: dict[str, Any]) -> list[str]:
    """The title, the protocol in a sentence and the best-of-N table (mean over frames and last frame)."""
    lines = [
        f"# Video prediction, {p['split']} objects",
        "",
        f"Best of {p['num_samples']} prior samples per clip and per metric (time-averaged); "
        f"{p['clips']} clips of {p['objects']} objects; {p['context_frames']} context + {p['horizon']} predicted "
        f"frames; support {p['support_size']} x {p['support_length']} frames; finetuning {p['finetune_steps']} steps "
        f"at lr {p['finetune_lr']}; seed {p['seed']}. Mean over predicted frames and at the last frame, ± s.e. over "
        "clips. LPIPS is a distance (lower is better).",
        "",
        "| method | PSNR mean | PSNR last | SSIM mean | SSIM last | LPIPS mean | LPIPS last |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, e in results["methods"].items():
        row = [label]
        for k, digits in _DIGITS.items():
            d = e["metrics"].get(k, {})
            row += [_cell(d, "mean", digits), _cell(d, "last", digits)]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _unselected_lines(results: dict[str, Any], p: dict[str, Any], metrics: list[str], horizons: list[str]
                      ) -> list[str]:
    """The single sample and the mean over N at every horizon (no selection by the ground truth)."""
    lines = ["", "## Without selection by the ground truth", "",
             f"Single sample (the first seeded prior sample) and mean over the {p['num_samples']} samples, "
             "mean over predicted frames ± s.e. over clips.", "",
             "| method | frames | " + " | ".join(f"{_NAMES[k]} single | {_NAMES[k]} mean over N" for k in metrics)
             + " |", "|---|---|" + "---|---|" * len(metrics)]
    for label, e in results["methods"].items():
        for h in horizons:
            b = e.get("horizons", {}).get(h, e)
            row = [label, f"{p['context_frames']} + {h}"]
            for k in metrics:
                row += [_cell(b["single_sample"].get(k, {}), "mean", _DIGITS[k]),
                        _cell(b["mean_over_n"].get(k, {}), "mean", _DIGITS[k])]
            lines.append("| " + " | ".join(row) + " |")
    return lines


def _paired_lines(paired: dict[str, Any], p: dict[str, Any], metrics: list[str], horizons: list[str]) -> list[str]:
    """The paired differences to the reference and the shares of the oracle's gain, per variant and horizon."""
    if not paired.get("horizons"):
        return []
    lines: list[str] = []
    ref = paired["reference"]
    pct = round(100 * paired["confidence"])
    for variant, title in (("single", "single sample"), ("mean_over_n", "mean over N")):
        lines += ["", f"## Paired differences to {ref} ({title})", "",
                  f"Per-clip differences of the mean over predicted frames on the same clips: mean and {pct} % "
                  f"paired percentile-bootstrap interval over clips ({paired['num_resamples']} resamples). "
                  "PSNR in dB; LPIPS: negative is better.", "",
                  "| comparison | frames | clips | " + " | ".join(_NAMES[k] for k in metrics) + " |",
                  "|---|---|---|" + "---|" * len(metrics)]
        for h in horizons:
            block = paired["horizons"].get(h, {}).get(variant, {})
            comparisons = list(next(iter(block.values()), {}))
            for cmp in comparisons:
                n = block[metrics[0]][cmp].get("n", "n/a")
                lines.append("| " + " | ".join([cmp, f"{p['context_frames']} + {h}", str(n)]
                                               + [_ci_cell(block[k][cmp], _DIGITS[k]) for k in metrics]) + " |")
            shares = (paired.get("share_of_oracle_gain") or {}).get(h, {})
            shares = shares.get(variant, {}) if isinstance(shares, dict) else {}
            for cmp in (next(iter(shares.values()), {}) if shares else []):
                e, o = cmp.split(" / ", 1)
                n = shares[metrics[0]][cmp].get("n", "n/a")
                lines.append("| " + " | ".join([f"share of the oracle's gain: ({e} - {ref}) / ({o} - {ref})",
                                                f"{p['context_frames']} + {h}", str(n)]
                                               + [_share_cell(shares[k][cmp]) for k in metrics]) + " |")
    return lines


def _swap_lines(swap: dict[str, Any], p: dict[str, Any], metrics: list[str], horizons: list[str]) -> list[str]:
    """The support swap's drops, own minus twin's and own minus a random object's context."""
    if not swap.get("methods"):
        return []
    pct = round(100 * p.get("bootstrap", {}).get("confidence", 0.95))
    lines = ["", "## Support swap", "",
             "One seeded sample per clip, the same random draws for every context: the object's own support "
             "set, its look-alike twin's, a random other object's (for the oracle: their hidden properties). "
             f"Drop = own - swapped, mean over predicted frames and {pct} % paired bootstrap interval; "
             "PSNR/SSIM: positive means the own context helps (LPIPS: negative). SAVP is a control (exactly 0).",
             "", "| method | frames | drop | clips | " + " | ".join(_NAMES[k] for k in metrics) + " |",
             "|---|---|---|---|" + "---|" * len(metrics)]
    for label, e in swap["methods"].items():
        for h in horizons:
            diffs = e["horizons"].get(h, {}).get("differences", {})
            for name, d in diffs.items():
                n = d[metrics[0]].get("n", "n/a")
                lines.append("| " + " | ".join([label, f"{p['context_frames']} + {h}", name, str(n)]
                                               + [_ci_cell(d[k], _DIGITS[k]) for k in metrics]) + " |")
    return lines


# ------------------------------------------------------------------------------------------- CLI


def write_results(out: Path, results: dict[str, Any]) -> None:
    """Writes ``out/results.md`` (:func:`markdown`) and ``out/results.json``, each atomically."""
    atomic_write_text(out / "results.md", markdown(results))
    atomic_write_text(out / "results.json", json.dumps(results, indent=2))


def _try_plot(name: str, notes: list[str], fn: Callable[..., Any], *args: Any, **kwargs: Any) -> str | None:
    """Runs one plot; a failure is logged as a warning (plot name and reason) and noted, not raised."""
    try:
        return str(fn(*args, **kwargs))
    except Exception as err:  # noqa: BLE001 -- a picture must never cost the results
        reason = f"{type(err).__name__}: {err}"
        logger.warning("plot %s failed (%s); the results are kept", name, reason)
        notes.append(f"plot {name} failed: {reason}")
        return None


def draw_plots(results, method_results, gif_rows, tsne_jobs, *, out, metrics, C, train_lengths, samples, split,
               seed, notes) -> dict[str, str]:
    """Draws the evaluation's pictures into ``out``: ``curves.png``, ``paired_per_frame.png``,
    ``predictions.gif`` and the t-SNE jobs; a picture that fails is logged and noted, never raised.

    Args:
        results: the results dict (its ``"paired"`` per-frame differences).
        method_results: label -> results entry (its best-of-N per-step curves).
        gif_rows: row label -> ``[clips, L, 3, H, W]`` uint8 frames (empty: no GIF).
        tsne_jobs: ``(key, embeddings, colours, path)`` from
            :func:`~evf_rl.evaluation.embeddings.context_embeddings`.
        out: the output directory.
        metrics, C, train_lengths, samples, split, seed: what the curves are labelled with.
        notes: collects the pictures that failed.

    Returns:
        File key -> path of every picture drawn.
    """
    # lazy: matplotlib loads only when a figure is drawn
    from evf_rl.evaluation import plots

    files: dict[str, str] = {}
    curves = {lbl: {k: (torch.tensor([np.nan if v is None else v for v in e["metrics"][k]["per_step_mean"]]),
                        torch.tensor([np.nan if v is None else v for v in e["metrics"][k]["per_step_se"]]))
                    for k in metrics} for lbl, e in method_results.items()}
    path = _try_plot("curves.png", notes, plots.per_step_curves, curves, out / "curves.png", metrics=list(metrics),
                     first_step=C + 1, train_length=max(train_lengths) if train_lengths else None,
                     title=f"best of {samples}, {split} objects")
    if path:
        files["curves"] = path
    per_frame = (results.get("paired") or {}).get("per_frame")
    if per_frame:
        path = _try_plot("paired_per_frame.png", notes, plots.difference_curves, per_frame, out / "paired_per_frame.png",
                         metrics=list(metrics), first_step=C + 1,
                         title=f"single sample minus {results['paired']['reference']}, {split} objects")
        if path:
            files["paired_per_frame"] = path
    if gif_rows:
        path = _try_plot("predictions.gif", notes, plots.video_grid_gif, gif_rows, out / "predictions.gif", fps=4)
        if path:
            files["predictions"] = path
    for key, emb, colour, target in tsne_jobs:
        path = _try_plot(target.name, notes, plots.tsne_plot, emb, colour, target, seed=seed)
        if path:
            files[key] = path
    return files
