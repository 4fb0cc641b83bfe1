"""The index half of :class:`~evf_rl.data.EpisodicDataset`: where query and support clips may lie
(segments, capacities, |D|), computed from the shards' segment starts without reading a frame."""

from __future__ import annotations

import logging
import operator
from typing import Any

import numpy as np

from evf_rl.data.intervals import capacity, draw_disjoint
from evf_rl.data.shards import manifest_stamp
from evf_rl.data.twins import look_alike_pairs

__all__ = ["EpisodicIndex", "as_int"]

logger = logging.getLogger(__name__)


def as_int(value: Any, name: str, *, minimum: int) -> int:
    try:
        if isinstance(value, bool):
            raise TypeError
        value = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an int, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


class EpisodicIndex:
    """Mixin of :class:`~evf_rl.data.EpisodicDataset`: clip starts, support draws and |D| per object.

    It reads ``self._segments`` (``{object_id: [[start, stop), ...]]}``), ``self._meta``,
    ``self._qstarts``, the clip/support lengths and sizes, and ``self._resolve_rng``; it (re)builds
    them through ``self._open_split`` and ``self._set_sizes``.
    """

    def _index_split(self, *, verify: bool, image_size: int | None) -> None:
        """Reads the split's shards (metadata and segments, no pixels) and checks the sizes against them."""
        self._verify = verify
        stamp = manifest_stamp(self.path)  # before the read: a change during it is seen next time
        self._manifest_stamp = None  # a read that fails part-way is tried again by the next refresh()
        self._open_split(verify=verify)
        self._set_sizes(image_size)
        if self.objects_per_batch > self.num_objects:
            raise ValueError(f"objects_per_batch={self.objects_per_batch} exceeds the {self.num_objects} objects "
                             f"of split {self.split!r}")
        self._check_lengths()
        self._twin_pairs = (look_alike_pairs(self.object_ids, self._meta, self._segments,
                                             pairs_needed=self.objects_per_batch // 2,
                                             where=f"split {self.split!r} of {self.path}") if self.pair_twins else [])
        self._manifest_stamp = stamp

    def refresh(self) -> bool:
        """Re-reads the dataset if its manifest changed since it was read: one ``os.stat`` otherwise.

        Pushes appended to a shard (:func:`evf_rl.data.write_rollouts`, ``rb.extend``) and new shards
        become visible: objects, segments, |D| and the open memory maps are rebuilt (``verify`` as
        the dataset was opened with), the served image size is kept. :meth:`draw` calls it, so the
        next batch may use the new data; the frames that were there keep their indices.

        Returns:
            Whether the dataset was re-read.
        """
        if manifest_stamp(self.path) == self._manifest_stamp:
            return False
        self._index_split(verify=self._verify, image_size=self.image_size)
        logger.info("re-read %s: its manifest changed (%d objects)", self.path, self.num_objects)
        return True

    def dataset_size(self, object_id: int, clip_length: int | None = None) -> int:
        """|D|: the number of trajectories (recorded pushes) in the object's data (module docstring).

        ``sum over segments of floor(segment_length / F)`` with F the shard's ``"frames_per_push"``
        (falling back to the clip length T when the shard records none): the number of pushes when
        segments hold whole pushes. An explicit ``clip_length`` counts non-overlapping clips of that
        length instead.
        """
        oid = self._check_object(object_id)
        if clip_length is not None:
            length = as_int(clip_length, "clip_length", minimum=1)
        elif self._meta[oid].get("frames_per_push") is not None:
            length = as_int(self._meta[oid]["frames_per_push"], "frames_per_push", minimum=1)
        else:
            length = self.clip_length
        seg = self._segments[oid]
        return int(capacity(seg[:, 1] - seg[:, 0], length).sum())

    def _check_object(self, object_id: int) -> int:
        oid = operator.index(object_id)
        if oid not in self._segments:
            raise KeyError(f"object {object_id} is not in split {self.split!r} of {self.path} (has {self.object_ids})")
        return oid

    def _check_lengths(self) -> None:
        t, ts, m = self.clip_length, self.support_length, self.support_size
        for oid in self.object_ids:
            seg = self._segments[oid]
            lengths = seg[:, 1] - seg[:, 0]
            if lengths.max() < t:
                raise ValueError(
                    f"clip_length={t} is longer than every segment of object {oid} "
                    f"(longest {int(lengths.max())} frames; segments {lengths.tolist()})"
                )
            if m == 0:
                continue
            if lengths.max() < ts:
                raise ValueError(
                    f"support_length={ts} is longer than every segment of object {oid} (longest {int(lengths.max())} frames)"
                )
            worst = self._min_support_capacity(seg, t, ts)
            if worst < m:
                raise ValueError(
                    f"support_size={m} is more than object {oid} can provide: with a query of {t} frames placed "
                    f"anywhere, as few as {worst} non-overlapping support clips of {ts} frames remain "
                    f"(segments {lengths.tolist()}); lower support_size, support_length or clip_length"
                )

    @staticmethod
    def _min_support_capacity(seg: np.ndarray, t: int, ts: int) -> int:
        """Fewest disjoint support clips left over any valid query placement."""
        lengths = seg[:, 1] - seg[:, 0]
        caps = capacity(lengths, ts)
        total = int(caps.sum())
        worst = None
        for (b, e), cap in zip(seg, caps):
            if e - b < t:
                continue
            q = np.arange(b, e - t + 1)
            left = capacity(q - b, ts) + capacity(e - q - t, ts)
            w = total - int(cap) + int(left.min())
            worst = w if worst is None else min(worst, w)
        assert worst is not None
        return worst

    def clips(self, object_id: int, clip_length: int | None = None, stride: int | None = None) -> np.ndarray:
        """Deterministic start frames of the object's clips, segment by segment.

        Args:
            object_id: catalogue index (must be in the split).
            clip_length: clip length (default T).
            stride: step between starts within a segment (default ``clip_length``: non-overlapping
                clips, the same for every method evaluated on this dataset).

        Returns:
            int64 array of start frames; each clip ``[s, s + clip_length)`` lies inside one segment.
        """
        length = self.clip_length if clip_length is None else as_int(clip_length, "clip_length", minimum=1)
        step = length if stride is None else as_int(stride, "stride", minimum=1)
        seg = self._segments[self._check_object(object_id)]
        starts = [np.arange(b, e - length + 1, step) for b, e in seg if e - b >= length]
        return np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, np.int64)

    def _query_starts(self, oid: int) -> np.ndarray:
        starts = self._qstarts.get(oid)
        if starts is None:
            starts = self._qstarts[oid] = self.clips(oid, self.clip_length, stride=1)
        return starts

    def support_for(
        self,
        object_id: int,
        *,
        exclude: tuple[int, int] | None = None,
        size: int | None = None,
        length: int | None = None,
        generator: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """Draws a support set of the object disjoint from a frame window.

        The draw is uniform over all sets of ``size`` pairwise non-overlapping clips of ``length``
        frames that lie inside segments and share no frame with ``exclude``.

        Args:
            object_id: catalogue index (must be in the split).
            exclude: ``(start, stop)`` frames (stop exclusive) no support clip may touch, typically
                the query window; None excludes nothing.
            size: number of clips (default M).
            length: frames per clip (default T_s).
            generator: a numpy Generator, an int seed, or None for the dataset's own generator.

        Returns:
            int64 array ``[size]`` of start frames, sorted.

        Raises:
            ValueError: fewer than ``size`` disjoint clips fit.
        """
        oid = self._check_object(object_id)
        size = self.support_size if size is None else as_int(size, "size", minimum=0)
        length = self.support_length if length is None else as_int(length, "length", minimum=1)
        rng = self._resolve_rng(generator)
        intervals = []
        for b, e in self._segments[oid]:
            if exclude is None:
                intervals.append((int(b), int(e)))
                continue
            a, z = int(exclude[0]), int(exclude[1])
            if z <= b or a >= e:
                intervals.append((int(b), int(e)))
                continue
            if a > b:
                intervals.append((int(b), a))
            if z < e:
                intervals.append((z, int(e)))
        return draw_disjoint(intervals, size, length, rng, oid)
