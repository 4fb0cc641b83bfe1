"""The loading half of :class:`~evf_rl.data.EpisodicDataset`: explicit clips read from the
memory-mapped shards into a batch TensorDict, area-downsampled to the model's size."""

from __future__ import annotations

import os
from collections import OrderedDict
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict

from evf_rl.data.episodic_index import as_int
from evf_rl.data.shards import Shard, open_shard
from evf_rl.data.twins import twin_index
from evf_rl.utils.pixels import downsample_mask, downsample_pixels

__all__ = ["ClipLoader"]

_MAX_OPEN_SHARDS = 64  # memory maps kept open per process (each holds 7 file descriptors)


class ClipLoader:
    """Mixin of :class:`~evf_rl.data.EpisodicDataset`: :meth:`load` and the per-process cache of open
    shards (reopened after a fork, never pickled)."""

    def _shard(self, oid: int) -> Shard:
        if self._pid != os.getpid():  # a forked worker: reopen the memory maps in this process
            self._shards = OrderedDict()
            self._pid = os.getpid()
        shard = self._shards.get(oid)
        if shard is None:
            shard = self._shards[oid] = open_shard(self.path, oid)
            while len(self._shards) > _MAX_OPEN_SHARDS:
                self._shards.popitem(last=False)
        else:
            self._shards.move_to_end(oid)
        return shard

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_shards"] = OrderedDict()  # never pickle memory maps (that would copy their contents)
        return state

    @staticmethod
    def _starts(object_ids, query_starts, support_starts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ids ``[B]``, query starts ``[B]`` and support starts ``[B, M]`` of :meth:`load`, checked."""
        oids = np.asarray(object_ids, dtype=np.int64).reshape(-1)
        qs = np.asarray(query_starts, dtype=np.int64).reshape(-1)
        b = len(oids)
        if len(qs) != b:
            raise ValueError(f"query_starts must have shape [{b}] like object_ids, got {list(np.shape(query_starts))}")
        ss = np.zeros((b, 0), np.int64) if support_starts is None else np.asarray(support_starts, dtype=np.int64)
        if ss.ndim != 2 or ss.shape[0] != b:
            raise ValueError(f"support_starts must have shape [{b}, M], got {list(ss.shape)}")
        return oids, qs, ss

    def load(
        self,
        object_ids: Sequence[int] | np.ndarray,
        query_starts: Sequence[int] | np.ndarray,
        support_starts: Sequence[Sequence[int]] | np.ndarray | None = None,
        *,
        clip_length: int | None = None,
        support_length: int | None = None,
    ) -> TensorDict:
        """Builds a batch from explicit clips (e.g. ``clips()`` + ``support_for()`` for evaluation).

        Args:
            object_ids: ``[B]`` catalogue indices.
            query_starts: ``[B]`` first frames of the query clips.
            support_starts: ``[B, M]`` first frames of the support clips (None: M = 0).
            clip_length: query length (default T; may exceed the training length).
            support_length: support clip length (default T_s).

        Returns:
            The batch TensorDict of the module docstring, on ``device``.

        Raises:
            ValueError: a clip runs past the shard's end or crosses a segment start.
        """
        t = self.clip_length if clip_length is None else as_int(clip_length, "clip_length", minimum=1)
        ts = self.support_length if support_length is None else as_int(support_length, "support_length", minimum=1)
        oids, qs, ss = self._starts(object_ids, query_starts, support_starts)
        b, m = ss.shape
        s = self.stored_image_size

        q_pix = np.empty((b, t, 3, s, s), np.uint8)
        q_act = np.empty((b, t, self.action_dim), np.float32)
        q_pose = np.empty((b, t, 3), np.float32)
        q_mask = np.empty((b, t, 1, s, s), np.bool_)
        s_pix = np.empty((b, m, ts, 3, s, s), np.uint8)
        s_act = np.empty((b, m, ts, self.action_dim), np.float32) if self.with_actions else None
        s_pose = np.empty((b, m, ts, 3), np.float32) if self.with_support_pose else None
        sizes = np.empty(b, np.float32)
        for i in range(b):
            oid = self._check_object(int(oids[i]))
            arrays = self._shard(oid).arrays
            sl = self._clip_slice(oid, int(qs[i]), t)
            q_pix[i] = arrays["pixels"][sl]
            q_act[i] = arrays["action"][sl]
            q_pose[i] = arrays["object_pose"][sl]
            q_mask[i] = arrays["pusher_mask"][sl]
            sizes[i] = self.dataset_size(oid)
            for j in range(m):
                sl = self._clip_slice(oid, int(ss[i, j]), ts)
                s_pix[i, j] = arrays["pixels"][sl]
                if s_act is not None:
                    s_act[i, j] = arrays["action"][sl]
                if s_pose is not None:
                    s_pose[i, j] = arrays["object_pose"][sl]

        query = TensorDict(
            {
                "pixels": self._resize_pixels(torch.from_numpy(q_pix)),
                "action": torch.from_numpy(q_act),
                "object_pose": torch.from_numpy(q_pose),
                "pusher_mask": self._resize_mask(torch.from_numpy(q_mask)),
                "start": torch.from_numpy(qs.copy()),
            },
            batch_size=[b],
        )
        support = TensorDict(
            {"pixels": self._resize_pixels(torch.from_numpy(s_pix)), "start": torch.from_numpy(ss.copy())},
            batch_size=[b],
        )
        if s_act is not None:
            support["action"] = torch.from_numpy(s_act)
        if s_pose is not None:
            support["object_pose"] = torch.from_numpy(s_pose)
        td = TensorDict(batch_size=[b])
        td.set(self.object_id_key, torch.from_numpy(oids.copy()))
        td.set(self.dataset_size_key, torch.from_numpy(sizes))
        if self.properties_dim:
            props = np.stack([self._properties[int(o)] for o in oids]).astype(np.float32)
            td.set(self.object_properties_key, torch.from_numpy(props))
            look_alike = np.stack([self._look_alike[int(o)] for o in oids]).astype(np.float32)
            td.set(self.look_alike_properties_key, torch.from_numpy(look_alike))
        td.set(self.query_key, query)
        td.set(self.support_key, support)
        if self.pair_twins:
            td.set(self.twin_index_key, torch.from_numpy(twin_index(self._twin_pairs, oids, qs)))
        if self.device is not None:
            td = td.to(self.device)
        return td

    def support_videos(
        self,
        object_id: int,
        *,
        size: int | None = None,
        length: int | None = None,
        generator: np.random.Generator | int | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A support set of the object on its own, as a planner or an encoder takes it: ``size``
        disjoint videos of ``length`` frames drawn by :meth:`support_for` (nothing excluded).

        Returns:
            ``(pixels [size, length, 3, H, W] uint8, actions [size, length, A] float32)`` on the CPU;
            actions are None for a dataset built ``with_actions=False``.
        """
        starts = self.support_for(object_id, size=size, length=length, generator=generator)
        query = [int(starts[0]) if len(starts) else 0]  # load() needs a query: one frame of the first video
        batch = self.load([object_id], query, [starts], clip_length=1, support_length=length)
        support = batch[self.support_key][0].cpu()
        return support["pixels"], support.get("action", None)

    def _resize_pixels(self, pix: torch.Tensor) -> torch.Tensor:
        return downsample_pixels(pix, self.stored_image_size // self.image_size)

    def _resize_mask(self, mask: torch.Tensor) -> torch.Tensor:
        return downsample_mask(mask, self.stored_image_size // self.image_size)

    def _clip_slice(self, oid: int, start: int, length: int) -> slice:
        seg = self._segments[oid]
        k = int(np.searchsorted(seg[:, 0], start, side="right")) - 1
        if start < 0 or k < 0 or start + length > seg[k, 1]:
            raise ValueError(
                f"clip [{start}, {start + length}) of object {oid} runs past its shard (N={int(seg[-1, 1])}) "
                f"or crosses a segment start (segment [{int(seg[max(k, 0), 0])}, {int(seg[max(k, 0), 1])}))"
            )
        return slice(start, start + length)
