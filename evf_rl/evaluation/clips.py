"""Which clips an evaluation scores: query clips, support sets, retrieval sets, swap partners, spec labels."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from evf_rl.data.twins import spec_appearance
from evf_rl.envs.objects import ObjectSpec

__all__ = ["retrieval_sets", "select_clips", "spec_labels", "support_starts", "swap_partners"]

# ------------------------------------------------------------------------------------------ clips


def select_clips(
    dataset: Any,
    *,
    clip_length: int,
    support_size: int,
    support_length: int,
    clips_per_object: int,
    seed: int = 0,
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], dict[int, str]]:
    """The evaluation's support sets and query clips, pairwise disjoint, deterministic given ``seed``.

    Args:
        dataset: an :class:`~evf_rl.data.EpisodicDataset` (its ``object_ids`` and ``clips()``).
        clip_length: ``L``, frames per query clip.
        support_size: ``M``, support clips per object.
        support_length: ``T_s``, frames per support clip.
        clips_per_object: at most this many query clips per object.
        seed: seeds the choice of query clips (one generator per object).

    Returns:
        ``(support, queries, skipped)``: object id -> sorted support starts ``[M]``; object id ->
        sorted query starts ``[<= clips_per_object]``; object id -> reason, for objects with no room
        for ``S`` and one query.

    Examples:
        >>> import tempfile
        >>> from evf_rl.data import EpisodicDataset
        >>> from evf_rl.data.synthetic import write_synthetic_dataset
        >>> root = write_synthetic_dataset(tempfile.mkdtemp(), objects=3, unseen=1, pushes_per_object=3)
        >>> ds = EpisodicDataset(root, split="unseen", clip_length=8, support_size=0)
        >>> s, q, _ = select_clips(ds, clip_length=8, support_size=2, support_length=5, clips_per_object=2)
        >>> s[2].tolist(), len(q[2])
        ([0, 5], 2)
    """
    support: dict[int, np.ndarray] = {}
    queries: dict[int, np.ndarray] = {}
    skipped: dict[int, str] = {}
    L = int(clip_length)
    for oid in dataset.object_ids:
        s_starts = support_starts(dataset, oid, support_size, support_length)
        if len(s_starts) < support_size:
            skipped[oid] = f"only {len(s_starts)} non-overlapping support clips of {support_length} frames"
            continue
        # Queries: a uniform draw among sets of pairwise disjoint L-frame clips (inside segments)
        # outside the span of the support clips; as many as fit, up to clips_per_object.
        span = (int(s_starts[0]), int(s_starts[-1]) + support_length) if support_size else None
        if span is not None and getattr(dataset, "support_exclude", "query") == "video":
            span = dataset.video_span(oid, *span)  # queries only from videos the support set does not touch
        rng = np.random.default_rng([int(seed), int(oid)])
        chosen = np.zeros(0, np.int64)
        for n in range(clips_per_object, 0, -1):
            try:
                chosen = dataset.support_for(oid, exclude=span, size=n, length=L, generator=rng)
                break
            except ValueError:  # fewer than n disjoint clips fit
                continue
        if len(chosen) == 0:
            skipped[oid] = f"no {L}-frame query clip outside the support set ({support_size} x {support_length} frames)"
            continue
        support[oid] = s_starts
        queries[oid] = np.sort(np.asarray(chosen, np.int64))
    return support, queries, skipped


def support_starts(dataset: Any, oid: int, size: int, length: int) -> np.ndarray:
    """The evaluation's support set of one object: the starts of its first ``size`` non-overlapping clips
    of ``length`` frames (:meth:`EpisodicDataset.clips`), fewer where fewer fit."""
    return np.asarray(dataset.clips(oid, length), np.int64)[:size]


def retrieval_sets(dataset: Any, oid: int, *, size: int, length: int, num_sets: int, seed: int) -> np.ndarray:
    """``[k, M]`` starts (each row sorted) of ``k <= num_sets`` pairwise disjoint support sets of ``M = size``
    clips of ``length`` frames of one object, drawn (seeded by ``seed`` and the object) among its
    non-overlapping clips: as many sets as fit."""
    clips = np.asarray(dataset.clips(oid, length), np.int64)  # non-overlapping
    k = min(int(num_sets), len(clips) // max(size, 1))
    rng = np.random.default_rng([int(seed), int(oid), 1])
    picked = clips[rng.permutation(len(clips))[: k * size]]
    return np.sort(picked.reshape(k, size), axis=1)


def swap_partners(dataset: Any, *, support_size: int, support_length: int, seed: int,
                  objects: Sequence[int]) -> tuple[dict[int, int | None], dict[int, int | None]]:
    """Per evaluated object: its look-alike twin and a seeded random other object (not a twin; for
    video groups whose spec names a ``"person"``, a group of another person): the partners of the
    support-swap test.

    Only objects of the split with room for a support set of ``support_size`` clips of
    ``support_length`` frames qualify; ``None`` where there is none.

    Returns:
        ``(twin_of, random_of)``: object id -> partner id or ``None``, for every id of ``objects``.
    """
    ids = [int(o) for o in dataset.object_ids
           if len(support_starts(dataset, o, support_size, support_length)) == support_size]
    specs = {o: dataset.spec(o) for o in {*ids, *(int(o) for o in objects)}}
    look = {o: spec_appearance(specs[o]) for o in ids}
    twin_of: dict[int, int | None] = {}
    random_of: dict[int, int | None] = {}
    for o in objects:
        key = spec_appearance(specs[o])
        twins = [t for t in ids if t != o and key is not None and look[t] == key]
        twin_of[o] = twins[0] if twins else None
        others = [t for t in ids if t != o and t not in twins]
        person = specs[o].get("person")  # video groups (KTH, walkers): another person's videos
        if person is not None:
            others = [t for t in others if specs[t].get("person") != person]
        rng = np.random.default_rng([int(seed), int(o), 4])
        random_of[o] = int(others[rng.integers(len(others))]) if others else None
    return twin_of, random_of


def spec_labels(dataset: Any, oid: int) -> dict[str, Any]:
    """Family and hidden properties of one object, from its spec (ObjectSpec, else the raw dict): what the
    t-SNE of the context embeddings is coloured by.

    Returns:
        ``{"family", "centre-of-mass offset (mm)", "extra mass (kg)", "mass (kg)", "friction"}`` (those the
        spec records; ``"gain"`` for the synthetic squares).
    """
    spec = dataset.spec(oid) or {}
    out: dict[str, Any] = {"family": str(spec.get("family", "unknown"))}
    try:

        obj = ObjectSpec.from_dict(spec)
        out["family"] = obj.family
        out["centre-of-mass offset (mm)"] = 1000.0 * float(math.hypot(*obj.com_offset))
        out["extra mass (kg)"] = float(obj.total_mass - obj.mass)
        out["mass (kg)"] = float(obj.total_mass)
        out["friction"] = float(obj.friction)
    except (TypeError, ValueError, KeyError):  # e.g. the synthetic "square" family: read the dict's fields
        weights = [w for w in spec.get("weights", []) or [] if len(w) == 3]
        mass = float(spec.get("mass", 0.0) or 0.0)
        extra = float(sum(w[2] for w in weights))
        total = mass + extra
        if weights and total > 0:
            cx = sum(w[0] * w[2] for w in weights) / total
            cy = sum(w[1] * w[2] for w in weights) / total
            out["centre-of-mass offset (mm)"] = 1000.0 * math.hypot(cx, cy)
        out["extra mass (kg)"] = extra
        if "mass" in spec:
            out["mass (kg)"] = total
        for key in ("gain", "friction"):
            if isinstance(spec.get(key), (int, float)):
                out[key] = float(spec[key])
    return out


