"""Interval combinatorics of the episodic sampler: segments, capacities, and uniform disjoint clip sets.

A support set is ``size`` pairwise non-overlapping clips of ``length`` frames inside the free
intervals of an object's frames (its segments, minus the query's window). :func:`draw_disjoint`
draws such a set uniformly among all of them.
"""

from __future__ import annotations

import math

import numpy as np

_REJECTION_ROUNDS = 4
_REJECTION_TRIES = 8


def segment_ids(segment_start: np.ndarray) -> np.ndarray:
    """[S, 2] (begin, end) of every segment, end exclusive."""
    n = len(segment_start)
    begins = np.flatnonzero(segment_start)
    ends = np.append(begins[1:], n)
    return np.stack([begins, ends], axis=1).astype(np.int64)


def capacity(lengths: np.ndarray, length: int) -> np.ndarray:
    return np.maximum(lengths, 0) // length


def draw_disjoint(
    intervals: list[tuple[int, int]], size: int, length: int, rng: np.random.Generator, oid: int
) -> np.ndarray:
    """Uniform draw of ``size`` pairwise non-overlapping clips of ``length`` inside free intervals.

    Rejection first; if that keeps failing, ways(l, k) = C(l - k*length + k, k) placements of k clips in an interval of l frames; a DP over
    intervals counts placements of m clips in the remaining intervals, which gives each interval's
    share exactly, then k clips inside an interval are a uniform k-subset in "stars and bars" form.
    """
    if size == 0:
        return np.zeros(0, np.int64)
    # Fast path: i.i.d. uniform starts conditioned on pairwise disjointness are uniform over sets
    # (every set of `size` disjoint clips has the same probability size!/V^size), so rejection is
    # exact; it almost always succeeds when the object has room to spare.
    begins = np.array([b for b, _ in intervals], np.int64)
    counts = np.array([max(e - b - length + 1, 0) for b, e in intervals], np.int64)
    num_valid = int(counts.sum())
    if num_valid >= size:
        offsets = np.cumsum(counts) - counts
        for _ in range(_REJECTION_ROUNDS):
            u = rng.integers(num_valid, size=(_REJECTION_TRIES, size))
            k = np.searchsorted(offsets, u, side="right") - 1
            cand = np.sort(begins[k] + (u - offsets[k]), axis=1)
            ok = (np.diff(cand, axis=1) >= length).all(axis=1)
            if ok.any():
                return cand[int(np.argmax(ok))]
    # Exact path (tight capacity): count placements per interval and sample the allocation.
    lens = [max(e - b, 0) for b, e in intervals]
    n = len(intervals)

    def ways(l: int, k: int) -> int:
        slack = l - k * length
        return math.comb(slack + k, k) if slack >= 0 else 0

    # total[i][m]: placements of m clips in intervals i..n-1
    total = [[0] * (size + 1) for _ in range(n + 1)]
    total[n][0] = 1
    for i in range(n - 1, -1, -1):
        for m in range(size + 1):
            total[i][m] = sum(ways(lens[i], k) * total[i + 1][m - k] for k in range(m + 1))
    if total[0][size] == 0:
        cap = sum(l // length for l in lens)
        raise ValueError(
            f"object {oid}: only {cap} non-overlapping clips of {length} frames fit outside the excluded window, "
            f"{size} requested"
        )
    starts: list[int] = []
    m = size
    for i, (b, _) in enumerate(intervals):
        if m == 0:
            break
        weights = np.array([float(ways(lens[i], k) * total[i + 1][m - k]) for k in range(m + 1)])
        k = int(rng.choice(m + 1, p=weights / weights.sum()))
        if k:
            slack = lens[i] - k * length
            y = np.sort(rng.choice(slack + k, size=k, replace=False))
            starts.extend((b + y + np.arange(k) * (length - 1)).tolist())
        m -= k
    return np.sort(np.asarray(starts, np.int64))
