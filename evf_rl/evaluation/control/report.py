"""Aggregates, the Markdown table, results.json and the per-push curve of a control evaluation."""

from __future__ import annotations

import json
import logging
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from evf_rl.utils.io import atomic_write_text, directory_lock
from evf_rl.checkpoints import run_name
from evf_rl.evaluation.control.settings import CONTROL_METHODS
from evf_rl.evaluation.statistics import (
    bootstrap_ci,
    paired_bootstrap_ci,
    paired_ratio_ci,
)

__all__ = ["aggregate_episodes", "episode_protocol", "merge_control_results", "merge_entries", "protocol_difference",
           "refuse_other_episodes", "write_results"]

logger = logging.getLogger(__name__)

# ------------------------------------------------------------------------------------ reporting


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", label).strip("-").lower() or "method"


def aggregate_episodes(task: str, episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """One method's row of a task/split table from its episodes.

    Args:
        task: ``"reposition"`` (the figure is the final error) or ``"track"`` (the mean error over time).
        episodes: the episodes' results (``final_mm``, ``errors_mm``, ``yaw_deg``, ``ms_per_replan``,
            ``replans``, ``wall_s``; tracking also ``mean_mm``).

    Returns:
        ``{"episodes", "num_episodes", "mean_mm", "median_mm", "mean_mm_per_push", "ms_per_replan",
        "ms_per_episode", "out_of_view", ...}``: re-positioning adds ``mean_yaw_deg``, tracking
        ``final_mm`` and ``median_final_mm``; with two episodes or more, 95 % bootstrap intervals
        ``mean_ci`` and ``median_ci``.
    """

    final = np.array([e["final_mm"] for e in episodes], dtype=float)
    out: dict[str, Any] = {"episodes": episodes, "num_episodes": len(episodes)}
    if len(final) >= 2:
        key = final if task == "reposition" else np.array([e["mean_mm"] for e in episodes], dtype=float)
        out["mean_ci"] = list(bootstrap_ci(key)[1:])
        out["median_ci"] = list(bootstrap_ci(key, statistic="median")[1:])
    # the error after each push (re-positioning: index 0 is the start), for the curve over pushes
    per_push = np.array([e["errors_mm"] for e in episodes], dtype=float)
    out["mean_mm_per_push"] = per_push.mean(axis=0).tolist()
    if task == "reposition":
        out.update(mean_mm=float(final.mean()), median_mm=float(np.median(final)))
        out["mean_yaw_deg"] = float(np.mean([e["yaw_deg"] for e in episodes]))
    else:
        over_time = np.array([e["mean_mm"] for e in episodes], dtype=float)
        out.update(mean_mm=float(over_time.mean()), final_mm=float(final.mean()),
                   median_mm=float(np.median(over_time)), median_final_mm=float(np.median(final)))
    replans = [e["ms_per_replan"] for e in episodes if e["replans"]]
    out["ms_per_replan"] = float(np.mean(replans)) if replans else 0.0
    out["ms_per_episode"] = float(1e3 * np.mean([e["wall_s"] for e in episodes]))
    out["out_of_view"] = sum(bool(e.get("out_of_view", False)) for e in episodes)  # ended: object left the view
    return out


def _comparisons(methods: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Every method against SAVP on the same episodes: mean-error ratio and difference, paired CIs."""

    base = next((label for label, v in methods.items() if v.get("base") == "SAVP"), None)
    if base is None:
        return {}
    ref = [e["final_mm"] for e in methods[base]["episodes"]]
    out: dict[str, Any] = {"reference": base}
    for label, v in methods.items():
        final = [e["final_mm"] for e in v["episodes"]]
        if label == base or len(final) != len(ref) or len(ref) < 2:
            continue
        ratio, lo, hi = paired_ratio_ci(final, ref) if sum(ref) > 0 else (math.nan, math.nan, math.nan)
        diff = paired_bootstrap_ci(final, ref)
        out[label] = {"ratio": ratio, "ratio_ci": [lo, hi], "diff_mm": diff.mean, "diff_ci": [diff.ci_low, diff.ci_high]}
    return out


def _markdown(results: dict[str, Any]) -> str:
    lines = ["# Visual MPC on the pushing benchmark (paper Table 1 layout)", ""]
    order = {m: i for i, m in enumerate(CONTROL_METHODS)}
    for task, title, types in (("reposition", "Re-positioning", (("mean", "mean_mm"), ("median", "median_mm"))),
                               ("track", "Trajectory tracking", (("mean", "mean_mm"), ("final", "final_mm")))):
        block = results.get("results", {}).get(task)
        if not block:
            continue
        labels = sorted({m for split in block.values() for m in split["methods"]},
                        key=lambda m: (order.get(m.split(" ")[0], 99), m))
        what = "final position error" if task == "reposition" else "mean over time / final offset"
        lines += [f"**{title}** (mm; {what})",
                  "", "| Method | Type | Seen | Unseen |", "|---|---|---|---|"]
        for label in labels:
            for name, key in types:
                cells = []
                for split in ("seen", "unseen"):
                    entry = block.get(split, {}).get("methods", {}).get(label)
                    ci = None if entry is None else entry.get({"mean": "mean_ci", "median": "median_ci"}.get(name, ""))
                    cells.append("–" if entry is None else f"{entry[key]:.1f}"
                                 + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else ""))
                lines.append(f"| {label} | {name} | {cells[0]} | {cells[1]} |")
        lines.append("")
        lines.append("Brackets: 95 % bootstrap interval over episodes.")
        lines.append("")
        for split, entry in sorted(block.items()):
            comp = entry.get("comparisons") or {}
            ref = comp.get("reference")
            rows = [(label, c) for label, c in comp.items() if label != "reference"]
            if rows:
                lines += [f"*{title}, {split}: each method against {ref} on the same episodes* (paired 95 % "
                          "bootstrap intervals; a ratio below 1 is a smaller final error)", "",
                          f"| Method | mean final error / {ref}'s | difference (mm) |", "|---|---|---|"]
                lines += [f"| {label} | {c['ratio']:.2f} [{c['ratio_ci'][0]:.2f}, {c['ratio_ci'][1]:.2f}] | "
                          f"{c['diff_mm']:+.1f} [{c['diff_ci'][0]:+.1f}, {c['diff_ci'][1]:+.1f}] |" for label, c in rows]
                lines.append("")
            curves = {m: v["mean_mm_per_push"] for m, v in entry["methods"].items() if v.get("mean_mm_per_push")}
            if curves and task == "reposition":
                n = max(len(c) for c in curves.values())
                lines += [f"*{title}, {split}: mean distance to the goal (mm) after each push*", "",
                          "| Method | " + " | ".join("start" if i == 0 else str(i) for i in range(n)) + " |",
                          "|---|" + "---|" * n]
                lines += [f"| {m} | " + " | ".join(f"{x:.1f}" for x in c) + " |" for m, c in curves.items()]
                lines.append("")
        for split, entry in sorted(block.items()):
            s = entry["settings"]
            n = {m: v["num_episodes"] for m, v in entry["methods"].items()}
            ms = ", ".join(f"{m} {v['ms_per_replan']:.0f} ms/replan" for m, v in entry["methods"].items()
                           if v["ms_per_replan"])
            lines.append(
                f"*{title}, {split}*: seeds {entry['seeds']}, {s['objects_per_seed']} object(s) per seed, episodes "
                f"{n}; CEM {s['num_candidates']} candidates, top {s['top_k']}, {s['optim_steps']} iteration(s), "
                f"horizon {s['planning_horizon']} push(es); cost {s.get('cost', 'pixel')}; "
                + (f"up to {s['max_pushes']} pushes"
                   + (" (stop when the best push is predicted to hurt)" if s.get("stop_early") else "")
                   + (f", goal {s['goal_pushes']} random push(es) away" if s.get("goal_pushes")
                      else f", goal {1e3 * s['goal_distance']:.0f} mm away")
                   if task == "reposition" else f"reference video of {s['track_pushes']} pushes")
                + f"; {entry['support_source']}; image {entry['image_size']} px (rendered at {s['render_size']})"
                + (" (quick budget)" if s.get("quick") else "") + (f"; {ms}" if ms else "") + ".")
        lines.append("")
    return "\n".join(lines)


# what makes two calls' episodes the same ones (the support modes may differ: they add EVF rows)
_EPISODE_KEYS = ("task", "split", "seeds", "objects", "catalogue", "data", "image_size")


def episode_protocol(entry: dict[str, Any]) -> list[Any]:
    """What makes two task/split tables' episodes the same ones: the protocol settings (the support modes
    aside; a table without ``cost`` planned with the pixel cost) and the task, split, seeds, objects,
    catalogue, data and image size, as JSON values."""
    settings = {"cost": "pixel", **{k: v for k, v in entry["settings"].items() if k != "support_modes"}}
    return json.loads(json.dumps([settings] + [entry.get(k) for k in _EPISODE_KEYS]))


def protocol_difference(old: dict[str, Any], new: dict[str, Any]) -> str | None:
    """The first setting in which two task/split tables' episodes differ, in words; ``None`` when they are
    the same episodes (what :func:`merge_entries` joins)."""
    a, b = episode_protocol(old), episode_protocol(new)
    names = ["settings"] + list(_EPISODE_KEYS)
    for name, x, y in zip(names, a, b):
        if name == "settings":
            for key in sorted(set(x) | set(y)):
                if x.get(key) != y.get(key):
                    return f"settings.{key}: {x.get(key)!r} in the table, {y.get(key)!r} in the new one"
        elif x != y:
            return f"{name}: {x!r} in the table, {y!r} in the new one"
    return None


def refuse_other_episodes(out: str | os.PathLike, new: dict[str, Any], runs: dict[str, str | None] | None = None
                          ) -> None:
    """Raises ``ValueError`` when ``out`` holds a table of ``new``'s task and split that ran other
    episodes or another protocol, naming the first setting that differs (:func:`protocol_difference`),
    or that holds one of the labels ``runs`` maps to a run (default: ``new``'s methods') from another run
    (another directory name), which joining would replace."""
    old = _read_results(Path(out) / "results.json").get(new["task"], {}).get(new["split"])
    if old is not None:
        _refuse(old, new, where=Path(out), runs=runs)


def _same_run(a: str | None, b: str | None) -> bool:
    """The same run name (a table regenerated from runs kept elsewhere is the same run; two weight
    averages, ``A/ema`` and ``B/ema``, are not)."""
    return (a is None and b is None) or (a is not None and b is not None and run_name(a) == run_name(b))


def _refuse(old: dict[str, Any], new: dict[str, Any], *, where: Path | None = None,
            runs: dict[str, str | None] | None = None) -> None:
    where = where or "this directory"
    diff = protocol_difference(old, new)
    if diff is not None:
        raise ValueError(f"control {new['task']}/{new['split']}: the table in {where} (methods "
                         f"{sorted(old['methods'])}) ran other episodes or another protocol ({diff}); plan or merge "
                         f"into another directory, or replace that table (evf-rl plan --overwrite, replace=True)")
    _refuse_other_runs(old, new, where=where, runs=runs)


def _refuse_other_runs(old: dict[str, Any], new: dict[str, Any], *, where: Path | str = "this directory",
                       runs: dict[str, str | None] | None = None) -> None:
    """Raises ``ValueError`` when ``old`` holds one of ``runs``' labels (default: ``new``'s) from another run."""
    runs = {label: v.get("run") for label, v in new.get("methods", {}).items()} if runs is None else runs
    clashes = [f"{label!r} from {old['methods'][label].get('run')} (this call's from {run})"
               for label, run in runs.items() if label in old["methods"]
               and not _same_run(old["methods"][label].get("run"), run)]
    if clashes:
        raise ValueError(f"control {new['task']}/{new['split']}: the table in {where} holds {', '.join(clashes)}; "
                         f"joining would replace it. Plan into another directory, give both runs to one call (the "
                         f"labels then name each run), or replace that table (evf-rl plan --overwrite, replace=True)")


def merge_entries(old: dict[str, Any] | None, new: dict[str, Any], *, replace: bool = False) -> dict[str, Any]:
    """``new`` (one call's task/split) merged into ``old`` when both ran the same episodes.

    Same episodes: the same task, split, seeds, objects, data, image size and protocol settings
    (the support modes aside). Then the methods are joined (``new`` replaces a label both have when
    it comes from the same run, or when ``replace``),
    the EVF support plans and modes are joined and ``wall_s`` is the calls' sum. Otherwise ``new``
    replaces ``old`` if ``replace``. Either way the paired comparisons against SAVP are computed
    over the returned entry's methods.

    Raises:
        ValueError: the episodes differ, or a label both have comes from two runs, and not ``replace``;
            the message names the first setting that differs, or the label and both runs.
    """
    diff = None if old is None else protocol_difference(old, new)
    if old is None or diff is not None:
        if old is not None:
            if not replace:
                _refuse(old, new)
            logger.warning("control %s/%s: other episodes or protocol than the table in this directory (%s); its "
                           "methods %s are replaced", new["task"], new["split"], diff, sorted(old["methods"]))
        return {**new, "comparisons": _comparisons(new["methods"])}
    if not replace:  # the episodes are the same (checked above); a label may still come from two runs
        _refuse_other_runs(old, new)
    methods = {label: v for label, v in old["methods"].items() if label not in new["methods"]}
    methods.update(new["methods"])
    modes = list(dict.fromkeys([*old["settings"].get("support_modes", ()), *new["settings"]["support_modes"]]))
    sources = [src for src in (old.get("support_source"), new.get("support_source")) if src and src != "no support"]
    merged = {**new, "methods": methods, "settings": {**new["settings"], "support_modes": modes},
              "support": {k: {**old.get("support", {}).get(k, {}), **new["support"].get(k, {})}
                          for k in ("size", "length")},
              "support_source": "; ".join(dict.fromkeys(sources)) or "no support",
              "wall_s": float(old.get("wall_s", 0.0)) + float(new["wall_s"])}
    merged["comparisons"] = _comparisons(methods)
    return merged


def write_results(out: Path, entry: dict[str, Any], videos: dict[str, dict[str, torch.Tensor]], *,
                  replace: bool = False) -> dict[str, Any]:
    """Writes one task/split's GIFs, and ``results.json`` / ``results.md`` merged with earlier ones.

    Returns the results dict written to ``results.json`` (the merged entry, its ``"summary"`` and
    ``"files"``, and every task/split of ``out`` under ``"results"``).

    Holds ``out``'s lock only while it reads, merges and writes, so calls with other methods on the
    same episodes may run in parallel into one ``out`` (:func:`merge_entries`)."""
    with directory_lock(out, purpose="evf-rl plan (results)", wait_s=600.0):
        return _merge_and_write(out, entry, videos, replace=replace)


def _read_results(json_path: Path) -> dict[str, Any]:
    if json_path.is_file():
        try:
            return json.loads(json_path.read_text()).get("results", {})
        except (ValueError, OSError):
            logger.warning("%s: unreadable, overwritten", json_path)
    return {}


def _merge_and_write(out: Path, entry: dict[str, Any], videos: dict[str, dict[str, torch.Tensor]], *,
                     replace: bool = False) -> dict[str, Any]:
    # lazy: matplotlib loads only when a figure is drawn
    from evf_rl.evaluation.plots import video_grid_gif

    task, split = entry["task"], entry["split"]
    json_path, md_path = out / "results.json", out / "results.md"
    results = _read_results(json_path)
    entry = merge_entries(results.get(task, {}).get(split), entry, replace=replace)
    results.setdefault(task, {})[split] = entry
    gifs = {label: out / f"{task}_{split}_{_slug(label)}.gif" for label in entry["methods"]}
    curve = out / f"{task}_{split}_per_push.png"
    files = {f"gif:{label}": str(path) for label, path in gifs.items() if label in videos or path.is_file()}
    if task == "reposition":
        files["curve"] = str(curve)
    summary = {label: {k: v[k] for k in ("mean_mm", "median_mm", "final_mm", "ms_per_replan") if k in v}
               for label, v in entry["methods"].items()}
    files.update(results=str(json_path), table=str(md_path))
    result = {**entry, "summary": summary, "files": files, "results": results}
    atomic_write_text(json_path, json.dumps(result, indent=2))  # the numbers first, then the pictures
    atomic_write_text(md_path, _markdown(result))
    logger.info("control %s/%s: %s", task, split, summary)
    for label, video in videos.items():
        try:
            video_grid_gif({"executed": video["executed"], "imagined": video["imagined"], "goal": video["goal"]},
                           gifs[label], fps=2.0)
        except Exception as err:  # noqa: BLE001 - a picture never costs the results
            logger.warning("control GIF %s not written: %s", gifs[label], err)
    if task == "reposition":
        try:
            _plot_per_push(entry, curve)
        except Exception as err:  # noqa: BLE001
            logger.warning("control curve %s not written: %s", curve, err)
    return result


def merge_control_results(out: str | os.PathLike, *sources: str | os.PathLike, replace: bool = False
                          ) -> dict[str, Any]:
    """Joins the ``results.json`` of other ``evf-rl plan`` output directories into ``out``.

    For calls that ran on other machines or into other directories: every task/split of every
    source is merged into ``out`` as if that call had written there (:func:`merge_entries`), and
    its GIFs are copied. Returns ``out``'s results dict (the last merged entry at the top level).

    Raises:
        FileNotFoundError: a source has no ``results.json``.
        ValueError: a source's table ran other episodes than ``out``'s table of that task and split,
            and not ``replace`` (nothing of that table is copied).
    """
    import shutil

    out = Path(out)
    result: dict[str, Any] = {}
    for src in map(Path, sources):
        if not (src / "results.json").is_file():
            raise FileNotFoundError(f"{src}: no results.json (not an evf-rl plan output directory)")
        for task, splits in _read_results(src / "results.json").items():
            for split, entry in splits.items():
                with directory_lock(out, purpose="evf-rl plan (merge)", wait_s=600.0):
                    if not replace:  # before any GIF is copied
                        refuse_other_episodes(out, entry)
                    for label in entry["methods"]:
                        gif = src / f"{task}_{split}_{_slug(label)}.gif"
                        if gif.is_file():
                            shutil.copyfile(gif, out / gif.name)
                    result = _merge_and_write(out, entry, videos={}, replace=replace)
    return result


def _plot_per_push(entry: dict[str, Any], path: Path) -> None:
    """The mean distance to the goal after each push, one line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    pushes = 1
    for label, v in entry["methods"].items():
        curve = v.get("mean_mm_per_push")
        if curve:
            ax.plot(range(len(curve)), curve, marker="o", label=f"{label} (n={v['num_episodes']})")
            pushes = max(pushes, len(curve))
    ax.set_xticks(range(pushes))
    ax.set_xlabel("pushes executed")
    ax.set_ylabel("mean distance to the goal (mm)")
    ax.set_title(f"re-positioning, {entry['split']} objects")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


