"""Twins pushed alike: the random stream look-alike objects share in generation, and the sampler's
look-alike pairs, their shared query starts and each clip's twin in a batch.

``evf-rl generate --paired-twins N`` places every object at rest every N pushes at a pose drawn,
with those N pushes, from :func:`twin_stream`, which depends only on the dataset seed, the object's
appearance and the segment, so twins start each segment alike. ``EpisodicDataset(pair_twins=True)``
then draws batches of one look-alike pair with the same start frames (:func:`draw_twin_queries`)
and names each item's twin (:func:`twin_index`, the ``"twin_index"`` key read by
``SetELBOLoss(twin_weight=)``).
"""

from __future__ import annotations

import itertools
import json
import math
import zlib
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from evf_rl.envs.objects import FAMILIES, ObjectSpec

__all__ = ["draw_twin_queries", "look_alike_groups", "look_alike_pairs", "spec_appearance", "start_pose", "twin_index",
           "twin_stream"]


def twin_stream(seed: int, spec: ObjectSpec, segment: int) -> np.random.Generator:
    """The random stream that every object looking like ``spec`` shares for one paired segment."""
    key = zlib.crc32(spec.appearance().encode())
    return np.random.default_rng(np.random.SeedSequence([seed, key, segment]))


def start_pose(rng: np.random.Generator, radius: float) -> tuple[float, float, float]:
    """A segment's start pose ``(x, y, yaw)``: uniform over the disc of ``radius`` and over yaw."""
    r = radius * math.sqrt(rng.uniform())
    angle = rng.uniform(-math.pi, math.pi)
    return r * math.cos(angle), r * math.sin(angle), float(rng.uniform(-math.pi, math.pi))


def spec_appearance(spec: dict) -> str | None:
    """A key equal for two shard spec dicts exactly when the objects look the same in every frame (that of
    :meth:`~evf_rl.envs.ObjectSpec.appearance` for a pushing object's); None for a spec without a look."""
    if not spec or "family" not in spec or "params" not in spec:
        return None
    return json.dumps([spec.get("family"), spec.get("params"), spec.get("rgba"), spec.get("half_height")],
                      sort_keys=True)


def look_alike_groups(object_ids: Sequence[int], meta: Mapping[int, dict]) -> dict[int, list[int]]:
    """Each object's look-alike group among ``object_ids`` (itself included): the objects of equal
    :func:`spec_appearance`. An object whose spec has no look is alone in its group.

    Examples:
        >>> box = {"family": "box", "params": {"half_x": 0.04, "half_y": 0.03}}
        >>> groups = look_alike_groups([0, 1, 2], {0: {"spec": box}, 1: {"spec": box}, 2: {}})
        >>> groups[0], groups[2]
        ([0, 1], [2])
    """
    by_look: dict[str, list[int]] = {}
    for oid in object_ids:
        look = spec_appearance(meta[oid].get("spec", {}))
        if look is not None:
            by_look.setdefault(look, []).append(oid)
    groups = {oid: group for group in by_look.values() for oid in group}
    return {oid: groups.get(oid, [oid]) for oid in object_ids}


def look_alike_pairs(object_ids: Sequence[int], meta: Mapping[int, dict], segments: Mapping[int, np.ndarray], *,
                     pairs_needed: int, where: str) -> list[tuple[int, int]]:
    """The look-alike pairs among ``object_ids``, checked to have been pushed alike.

    Args:
        object_ids: the split's objects.
        meta: each object's shard ``meta.json`` (its ``"spec"`` and ``"paired_twins"``).
        segments: each object's ``[S, 2]`` segments.
        pairs_needed: the pairs one batch draws (K/2).
        where: the dataset, for the messages.

    Raises:
        ValueError: an object without a pushing-object spec, twins not pushed alike (their shards
            record no or different ``paired_twins``, or different segments), or too few pairs.
    """
    for oid in object_ids:
        spec = meta[oid].get("spec", {})
        if spec.get("family") not in FAMILIES or "params" not in spec:
            raise ValueError(f"pair_twins=True: object {oid} of {where} has no pushing-object spec "
                             f"to find its look-alike twin by")
    groups = dict.fromkeys(tuple(group) for group in look_alike_groups(object_ids, meta).values())
    pairs = [pair for group in groups for pair in itertools.combinations(group, 2)]
    for a, b in pairs:
        alike = [meta[o].get("paired_twins", 0) for o in (a, b)]
        if not alike[0] or alike[0] != alike[1] or not np.array_equal(segments[a], segments[b]):
            raise ValueError(
                f"pair_twins=True: look-alike objects {a} and {b} of {where} were not pushed alike "
                f"(their shards record paired_twins {alike}); generate the data with `evf-rl generate --paired-twins N`"
            )
    if len(pairs) < pairs_needed:
        raise ValueError(f"pair_twins=True needs {pairs_needed} look-alike pairs in {where}, found {len(pairs)}")
    return pairs


def draw_twin_queries(pairs: Sequence[tuple[int, int]], query_starts: Callable[[int], np.ndarray], *, num_pairs: int,
                      batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(object_ids [B], query_starts [B])``: ``num_pairs`` distinct pairs, each pair's share of the
    batch split evenly between its twins, the second twin's clips starting where the first's do."""
    counts = [len(c) for c in np.array_split(np.arange(batch_size), num_pairs)]
    if any(n % 2 for n in counts):
        raise ValueError(f"pair_twins=True: batch_size={batch_size} must split into an even number of items per "
                         f"pair ({num_pairs} pairs)")
    oids, qs = [], []
    for pair, n in zip(rng.choice(len(pairs), size=num_pairs, replace=False), counts):
        a, twin = pairs[int(pair)]
        starts = query_starts(a)
        shared = starts[rng.integers(len(starts), size=n // 2)]
        oids += [a] * (n // 2) + [twin] * (n // 2)
        qs += [*shared, *shared]
    return np.asarray(oids, np.int64), np.asarray(qs, np.int64)


def twin_index(pairs: Sequence[tuple[int, int]], object_ids: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``[B]``: each item's twin clip in the batch (the twin object's clip at the same start, matched in
    order), -1 where there is none.

    Examples:
        >>> twin_index([(0, 1)], np.array([0, 0, 1, 1, 2]), np.array([5, 9, 5, 9, 5])).tolist()
        [2, 3, 0, 1, -1]
    """
    twin_of = {o: t for a, b in pairs for o, t in ((a, b), (b, a))}
    index = np.full(len(object_ids), -1, np.int64)
    for i, (oid, start) in enumerate(zip(object_ids.tolist(), starts.tolist())):
        if index[i] >= 0 or oid not in twin_of:
            continue
        for j in range(i + 1, len(object_ids)):
            if index[j] < 0 and object_ids[j] == twin_of[oid] and starts[j] == start:
                index[i], index[j] = j, i
                break
    return index
