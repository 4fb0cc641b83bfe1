"""Paired differences to SAVP with bootstrap intervals, and the support-swap test."""

from __future__ import annotations

import logging
from typing import Any, Callable

import torch
from tensordict import TensorDict

from evf_rl.evaluation.clips import _support_starts, _swap_partners
from evf_rl.evaluation.sampling import (
    _VARIANTS,
    _derive_seed,
    _make_draw,
    _num,
    _step_metrics,
)
from evf_rl.evaluation.statistics import paired_bootstrap_ci, share_of_gain

logger = logging.getLogger(__name__)

_SWAP_VARIANTS = ("own", "twin", "random")



# ---------------------------------------------------------------------------- paired statistics


def _stats_or_note(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
    try:
        return {k: (_num(v) if isinstance(v, float) else v) for k, v in fn(*args, **kwargs).to_dict().items()}
    except ValueError as err:
        return {"note": str(err)}


def _paired_differences(all_methods, per_clip_values, *, horizons, metrics, notes, num_resamples, confidence,
                        seed) -> dict[str, Any]:
    """Every method minus SAVP (paired over clips) and EVF's share of the oracle's gain."""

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
        for v in _VARIANTS:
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


def frame_windows(horizons: tuple[int, ...]) -> list[tuple[int, int]]:
    """The predicted frames ``(first, last)`` (1-based) that :func:`_by_frame` groups: the first frame alone,
    then the frames up to each horizon, e.g. ``(10, 20)`` -> ``[(1, 1), (2, 10), (11, 20)]``."""
    edges = sorted({1, *horizons})
    return [(a + 1, b) for a, b in zip([0] + edges[:-1], edges)]


def _by_frame(per_clip_values, ref, others, *, horizons, metrics, boot) -> tuple[dict[str, Any], dict[str, Any]]:
    """Single-sample differences to ``ref``, paired over clips, at every predicted frame and over
    :func:`frame_windows` (where along the rollout a method gains: the first frames or the later ones),
    from each method's ``("per_step", metric)`` values ``[clips, K]``."""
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


def _with_context_of(td: TensorDict, other: TensorDict, props: torch.Tensor | None) -> TensorDict:
    """``td`` with its support set replaced by ``other``'s ``[1]``, and (if given) its object properties and
    ``other``'s look-alike mean."""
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


def _support_swap(swap_methods, dataset, objects, batches, queries, *, support_size, support_length, C, horizons,
                  metrics, lpips_model, seed, device, notes, boot) -> dict[str, Any]:
    """The support-swap test (module docstring): own / twin / random context, one seeded sample each."""

    twin_of, random_of = _swap_partners(dataset, support_size=support_size, support_length=support_length,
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
        s = _support_starts(dataset, p, support_size, support_length)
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
                    variants[name] = _with_context_of(td, other_td[p], other_props[p])
            for name, tdv in variants.items():
                gen = torch.Generator(device=device).manual_seed(_derive_seed(seed, o, 3))  # same draws each
                with torch.no_grad():
                    s = _make_draw(meth.model, tdv, C)(1, gen)
                    per_step = _step_metrics(s, target, metrics, lpips_model)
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
                "per_clip": {v: {k: [None if x is None else _num(x) for x in values[h, v, k]] for k in metrics}
                             for v in _SWAP_VARIANTS},
            }
        result["methods"][meth.label] = entry
    return result


