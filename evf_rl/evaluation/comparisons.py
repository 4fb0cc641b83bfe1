"""Paired differences to SAVP with bootstrap intervals, and the support-swap test."""

from __future__ import annotations

import logging
from typing import Any, Callable

import torch
from tensordict import TensorDict

from evf_rl.evaluation.clips import support_starts, swap_partners
from evf_rl.evaluation.results_file import frame_windows
from evf_rl.evaluation.sampling import VARIANTS, derive_seed, finite_or_none, make_draw, step_metrics
from evf_rl.evaluation.statistics import paired_bootstrap_ci, share_of_gain

__all__ = ["paired_differences", "support_swap", "with_context_of"]

logger = logging.getLogger(__name__)

_SWAP_VARIANTS = ("own", "twin", "random")



# ---------------------------------------------------------------------------- paired statistics


def _stats_or_note(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
    try:
        return {k: (finite_or_none(v) if isinstance(v, float) else v) for k, v in fn(*args, **kwargs).to_dict().items()}
    except ValueError as err:
        return {"note": str(err)}


def paired_differences(all_methods, per_clip_values, *, horizons, metrics, notes, num_resamples, confidence,
                       seed) -> dict[str, Any]:
    """Every method minus SAVP (paired over clips) and EVF's share of the oracle's gain.

    Args:
        all_methods: the evaluated :class:`~evf_rl.evaluation.methods.Method` s; the reference is the one
            labelled ``"SAVP"``, else the first of base SAVP.
        per_clip_values: label -> ``{(horizon, variant, metric): [clips]}`` time averages and
            ``{("per_step", metric): [clips, K]}`` (as :func:`~evf_rl.evaluation.sampling.score_method`
            returns them).
        horizons, metrics: what to compare; ``notes`` collects what was skipped.
        num_resamples, confidence, seed: the paired bootstrap's.

    Returns:
        The ``"paired"`` block of ``results.json``: per horizon, variant, metric and method the
        :func:`~evf_rl.evaluation.statistics.paired_bootstrap_ci` fields, the shares of the oracle's gain,
        and the differences by predicted frame (``"per_frame"``, ``"frame_windows"``); a ``"note"`` when
        no SAVP was evaluated.
    """

    labels = [m.label for m in all_methods]
    ref = "SAVP" if "SAVP" in labels else next((m.label for m in all_methods if m.base == "SAVP"), None)
    out: dict[str, Any] = {"reference": ref, "num_resamples": num_resamples, "confidence": confidence, "seed": seed,
                           "difference": "method - reference, per clip; LPIPS: negative is better"}
    if ref is None:
        out["note"] = "no SAVP method evaluated: paired differences skipped"
        notes.append(out["note"])
        return out
    boot = dict(num_resamples=num_resamples, confidence=confidence, seed=seed)
    evfs = [m.label for m in all_methods if m.base == "EVF"]
    oracles = [m.label for m in all_methods if m.base == "oracle"]
    out["horizons"], out["share_of_oracle_gain"] = {}, {}
    for h in horizons:
        diffs: dict[str, Any] = {}
        shares: dict[str, Any] = {}
        for v in VARIANTS:
            diffs[v] = {k: {f"{lbl} - {ref}": _stats_or_note(paired_bootstrap_ci, per_clip_values[lbl][h, v, k],
                                                              per_clip_values[ref][h, v, k], **boot)
                            for lbl in labels if lbl != ref} for k in metrics}
            shares[v] = {k: {f"{e} / {o}": _stats_or_note(share_of_gain, per_clip_values[e][h, v, k],
                                                          per_clip_values[ref][h, v, k],
                                                          per_clip_values[o][h, v, k], **boot)
                             for e in evfs for o in oracles} for k in metrics}
        out["horizons"][str(h)] = diffs
        if evfs and oracles:
            out["share_of_oracle_gain"][str(h)] = shares
    if not (evfs and oracles):
        out["share_of_oracle_gain"] = {"note": "needs an EVF and an oracle run"}
    others = [lbl for lbl in labels if lbl != ref]
    if others:
        out["per_frame"], out["frame_windows"] = _by_frame(per_clip_values, ref, others, horizons=horizons,
                                                           metrics=metrics, boot=boot)
    return out


def _by_frame(per_clip_values, ref, others, *, horizons, metrics, boot) -> tuple[dict[str, Any], dict[str, Any]]:
    """Single-sample differences to ``ref``, paired over clips, at every predicted frame and over
    :func:`~evf_rl.evaluation.results_file.frame_windows` (where along the rollout a method gains: the first
    frames or the later ones), from each method's ``("per_step", metric)`` values ``[clips, K]``."""
    def stats(lbl, k, cols):
        a, b = per_clip_values[lbl]["per_step", k], per_clip_values[ref]["per_step", k]
        return _stats_or_note(paired_bootstrap_ci, a[:, cols].mean(1), b[:, cols].mean(1), **boot)

    K = horizons[-1]
    per_frame = {k: {f"{lbl} - {ref}": [stats(lbl, k, slice(t, t + 1)) for t in range(K)] for lbl in others}
                 for k in metrics}
    windows = {f"{a}-{b}" if a < b else str(a): {k: {f"{lbl} - {ref}": stats(lbl, k, slice(a - 1, b))
                                                     for lbl in others} for k in metrics}
               for a, b in frame_windows(horizons)}
    return per_frame, windows


# ---------------------------------------------------------------------------------- support swap


def with_context_of(td: TensorDict, other: TensorDict, props: torch.Tensor | None) -> TensorDict:
    """``td`` with its support set replaced by ``other``'s ``[1]``, and (if given) its object properties by
    ``props`` ``[1, P]`` and its look-alike mean by ``other``'s: the batch of the support-swap test, whose
    queries are untouched (a clone; ``td`` is not changed)."""
    B = td.batch_size[0]
    swapped = td.clone()
    for key in td["support"].keys(include_nested=True, leaves_only=True):
        v = other["support"].get(key)
        swapped.set(("support", *((key,) if isinstance(key, str) else key)),
                    v.expand(B, *v.shape[1:]).to(td.device).clone())
    if props is not None and "object_properties" in td.keys():
        swapped.set("object_properties", props.to(td.device).expand(B, -1).clone())
    if "look_alike_properties" in td.keys() and "look_alike_properties" in other.keys():  # the oracle's control
        swapped.set("look_alike_properties", other["look_alike_properties"].to(td.device).expand(B, -1).clone())
    return swapped


def support_swap(swap_methods, dataset, objects, batches, queries, *, support_size, support_length, C, horizons,
                 metrics, lpips_model, seed, device, notes, boot) -> dict[str, Any]:
    """The support-swap test (:mod:`evf_rl.evaluation.prediction`): one seeded sample per clip predicted from
    the object's own support set, its look-alike twin's and a random other object's, the same draws each.

    Args:
        swap_methods: the methods to swap (EVF, oracle, and SAVP as the control whose drop is 0).
        dataset, objects, batches, queries: the evaluation's data and query clips (``batches[o]`` per object).
        support_size, support_length, C, horizons, metrics, lpips_model, seed, device: as the evaluation's.
        notes: collects what could not be swapped.
        boot: the paired bootstrap's ``num_resamples``, ``confidence`` and ``seed``.

    Returns:
        The ``"swap"`` block of ``results.json``: the partners, and per method and horizon the paired drops
        ``own - twin`` and ``own - random`` and the per-clip values of each context.
    """

    twin_of, random_of = swap_partners(dataset, support_size=support_size, support_length=support_length,
                                        seed=seed, objects=objects)
    no_twin = [o for o in objects if twin_of[o] is None]
    if no_twin:
        notes.append(f"support swap: {len(no_twin)} of {len(objects)} objects have no look-alike twin in the "
                     f"split with room for a support set ({no_twin})")
    if any(random_of[o] is None for o in objects):
        notes.append("support swap: some objects have no other (non-twin) object to borrow a support set from")
    partners = sorted({p for o in objects for p in (twin_of[o], random_of[o]) if p is not None})
    has_props = bool(getattr(dataset, "properties_dim", 0))
    other_td = {}
    for p in partners:
        s = support_starts(dataset, p, support_size, support_length)
        other_td[p] = dataset.load([p], [int(s[0])], [s], clip_length=support_length, support_length=support_length)
    other_props = {p: torch.as_tensor(dataset.object_properties(p))[None] if has_props else None for p in partners}

    n_clips = sum(len(queries[o]) for o in objects)
    offsets, i = {}, 0
    for o in objects:
        offsets[o], i = i, i + len(queries[o])
    result: dict[str, Any] = {
        "twin_of": {str(o): twin_of[o] for o in objects},
        "random_of": {str(o): random_of[o] for o in objects},
        "drop": "own - swapped, per clip (PSNR/SSIM: positive means the own context helps; LPIPS: negative)",
        "methods": {},
    }
    for meth in swap_methods:
        values = {(h, v, k): [None] * n_clips for h in horizons for v in _SWAP_VARIANTS for k in metrics}
        for o in objects:
            td = batches[o].to(device)
            target = td["query", "pixels"][:, C:]
            variants = {"own": td}
            for name, p in (("twin", twin_of[o]), ("random", random_of[o])):
                if p is not None:
                    variants[name] = with_context_of(td, other_td[p], other_props[p])
            for name, tdv in variants.items():
                gen = torch.Generator(device=device).manual_seed(derive_seed(seed, o, 3))  # same draws each
                with torch.no_grad():
                    s = make_draw(meth.model, tdv, C)(1, gen)
                    per_step = step_metrics(s, target, metrics, lpips_model)
                for k in metrics:
                    for h in horizons:
                        clip_means = per_step[k][:, 0, :h].mean(-1).tolist()
                        for j, x in enumerate(clip_means):
                            values[h, name, k][offsets[o] + j] = float(x)
        entry: dict[str, Any] = {"base": meth.base, "control": meth.base == "SAVP", "horizons": {}}
        for h in horizons:
            diffs: dict[str, Any] = {}
            for name in ("twin", "random"):
                diffs[f"own - {name}"] = {}
                for k in metrics:
                    pairs = [(a, b) for a, b in zip(values[h, "own", k], values[h, name, k]) if b is not None]
                    diffs[f"own - {name}"][k] = _stats_or_note(
                        paired_bootstrap_ci, [a for a, _ in pairs], [b for _, b in pairs], **boot)
            entry["horizons"][str(h)] = {
                "differences": diffs,
                "per_clip": {v: {k: [None if x is None else finite_or_none(x) for x in values[h, v, k]]
                                 for k in metrics} for v in _SWAP_VARIANTS},
            }
        result["methods"][meth.label] = entry
    return result


