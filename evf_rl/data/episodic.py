"""Episodic (support / query) sampling of the pushing dataset into TensorDict batches.

One batch item is a *query* clip to predict and a *support set* of M other clips of the same
object (the "experiences" of the paper, from which the context c is inferred). Dimensions:
B batch, M support clips, T query length, T_s support length, H = W image size, A action dim (4 for pushing, 0 for action-free video).

Batch layout, a TensorDict of batch size ``[B]``:

=================================  ==============================  =========================================
key                                shape / dtype                   meaning
=================================  ==============================  =========================================
``"object_id"``                    ``[B]`` int64                   catalogue index of the object
``"dataset_size"``                 ``[B]`` float32                 \\|D\\| of that object (see below)
``("query", "pixels")``            ``[B, T, 3, H, W]`` uint8       the clip to predict
``("query", "action")``            ``[B, T, 4]`` float32           ``action[t]`` moves frame t to t+1
``("query", "object_pose")``       ``[B, T, 3]`` float32           ground-truth (x, y, yaw)
``("query", "pusher_mask")``       ``[B, T, 1, H, W]`` bool        pixels covered by the pusher
``("query", "start")``             ``[B]`` int64                   first frame of the clip in the shard
``"object_properties"``            ``[B, P]`` float32              the object's true hidden properties
                                                                   (oracle context; absent when P = 0)
``"look_alike_properties"``        ``[B, P]`` float32              their mean over the object's look-alike
                                                                   group in the split (an oracle control)
``"twin_index"``                   ``[B]`` int64                   the batch index of the item's twin
                                                                   clip, -1 if none (``pair_twins=True``)
``("support", "pixels")``          ``[B, M, T_s, 3, H, W]`` uint8  M other clips of the same object
``("support", "action")``          ``[B, M, T_s, 4]`` float32      only with ``with_actions=True``
``("support", "object_pose")``     ``[B, M, T_s, 3]`` float32      only with ``with_support_pose=True``
``("support", "start")``           ``[B, M]`` int64                first frames of the support clips
=================================  ==============================  =========================================

The sub-TensorDicts have batch size ``[B]`` (they also hold the per-item ``"start"``).

Sampling rules:

- A clip is a run of consecutive frames of one object that never crosses a segment start (a frame
  where the object was teleported / re-centred), except at the clip's own first frame.
- Query clips are uniform over all valid start frames of the object (random time crops, as the
  Omnipush loader does). The B queries are drawn independently (they may overlap each other).
- Each item's support set is drawn uniformly among all sets of M pairwise non-overlapping clips
  that share no frame with that item's query window ("without replacement", paper §3, and
  disjoint from the query, unlike the authors' released loader).
- ``objects_per_batch=1`` (default; the paper's batches of 8 from one object) draws all B items from
  one object; ``K > 1`` draws K distinct objects and splits B among them as evenly as possible
  (items grouped by object).
- ``pair_twins=True`` (with an even K) draws K/2 look-alike pairs (objects of equal
  :meth:`~evf_rl.envs.ObjectSpec.appearance`) and gives both twins of a pair the same query start
  frames. On data pushed alike (``evf-rl generate --paired-twins N``) the twins' clips then start at
  the same pose under the same push, so the only explanation of their different futures is the
  hidden properties: a training signal that pays for using the context.
- ``|D|`` (``"dataset_size"``) is the number of trajectories of the object, the "trajectories" of
  the set-level ELBO's ``γ/|D|`` term: one trajectory is one recorded push, so |D| is
  ``sum over segments of floor(segment_length / F)`` with F the shard's ``"frames_per_push"``
  (``meta.json``; 12 for generated data), i.e. the number of pushes when segments hold whole pushes
  (100 pushes give |D| = 100 whatever the training clip length T). Shards that record no
  ``"frames_per_push"`` fall back to F = T (the number of non-overlapping training clips).

``"object_properties"`` are the normalised hidden properties of the object's spec
(:meth:`~evf_rl.envs.ObjectSpec.hidden_properties`: centre-of-mass offset / R in the object frame,
weight-to-body mass ratio / 4, pusher friction), or the spec's own ``"hidden_properties"`` list for
other datasets (the synthetic squares store their hidden gain there). Only the oracle context of
``make_world_model("oracle", ...)`` reads them; the learned models never see them. ``"look_alike_properties"``
is their mean over the objects of the split that look like the item's object (itself and its twins:
equal :meth:`~evf_rl.envs.ObjectSpec.appearance`; an object without a pushing-object spec is alone),
read by the oracle's ``oracle_properties="look-alike"`` control.

TorchRL's replay buffers are not used here: no sampler groups slices by object, and support sets
must exclude the query window. Arrays stay memory-mapped; a batch copies
only the sampled crops. Memory maps are opened lazily in
each process (DataLoader workers reopen them, and they are never pickled).

Reference: paper §3 (set-level objective, support sets of M ≤ 5 trajectories), §4 (Omnipush,
batches of one object).
"""

from __future__ import annotations

import copy
import logging
import os
from collections import OrderedDict
from pathlib import Path
from typing import Any, Iterator, Literal

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey
from torch.utils.data import IterableDataset, get_worker_info

from evf_rl.data.clip_loading import ClipLoader
from evf_rl.data.episodic_index import EpisodicIndex, as_int
from evf_rl.data.intervals import segment_ids
from evf_rl.data.properties import split_properties
from evf_rl.data.shards import Shard, open_shard, read_manifest, shard_dir
from evf_rl.data.twins import draw_twin_queries
from evf_rl.utils.pixels import (  # re-exported: the dataset's downsampling
    downsample_mask,
    downsample_pixels,
)

__all__ = ["EpisodicDataset", "SPLITS", "downsample_mask", "downsample_pixels"]

logger = logging.getLogger(__name__)

SPLITS = ("seen", "unseen", "all")


class EpisodicDataset(EpisodicIndex, ClipLoader, IterableDataset):
    """Support/query batches of one object (or a few) from a shard directory.

    Args:
        path: the dataset directory (holding ``manifest.json`` and ``shards/``).
        split: ``"seen"``, ``"unseen"`` or ``"all"``; each shard's ``meta.json`` ``"split"`` decides
            (falling back to the manifest's top-level ``"split"`` when that is "seen"/"unseen" and
            the shard records none; otherwise only ``"all"`` can read it).
        clip_length: T, frames per query clip (>= 2).
        support_size: M, support clips per item (0 gives empty support tensors).
        support_length: T_s, frames per support clip (default: ``clip_length``).
        with_actions: include ``("support", "action")``.
        with_support_pose: include ``("support", "object_pose")``.
        objects_per_batch: K distinct objects per batch (1: the whole batch from one object).
        pair_twins: draw the K objects as K/2 look-alike pairs whose items share their query starts
            (K even; every pair's objects must have been pushed alike, ``evf-rl generate
            --paired-twins N``). Objects without a twin in the split are not drawn.
        batch_size: B of the batches yielded by iteration (``sample`` takes its own).
        seed: seed of the sampling generator (None: fresh entropy). Same seed, same batches.
        device: device of the returned batches (default CPU).
        verify: recompute every shard's checksums when the dataset is opened (reads all data once).
        image_size: serve frames at this size (a divisor of the stored size): pixels are
            area-averaged and pusher masks max-pooled at load time, so smaller presets train on the
            default 64 px dataset. None keeps the stored size.
        support_exclude: what a support set must not touch: ``"query"`` (the query window, the
            paper's pushing protocol) or ``"video"`` (every frame sharing a ``push_index`` with the
            query: for KTH the query's whole video, so that the support set is the group's other
            videos, as in the paper's KTH protocol).
        object_id_key, dataset_size_key, object_properties_key, look_alike_properties_key, query_key,
            support_key, twin_index_key: output keys.

    Raises:
        ValueError: an unknown split, a split without objects, a clip longer than some object's
            segments allow, or a support set larger than an object can provide disjointly from
            every possible query.
        ShardError: a shard or the manifest is missing, truncated or corrupt (the message starts
            with the offending file's path).

    Examples:
        >>> import tempfile, numpy as np
        >>> from evf_rl.data import write_manifest, write_shard
        >>> root, n, s = tempfile.mkdtemp(), 48, 16
        >>> for oid in (0, 1):
        ...     info = write_shard(root, oid, {
        ...         "pixels": np.zeros((n, 3, s, s), np.uint8), "action": np.zeros((n, 4), np.float32),
        ...         "object_pose": np.zeros((n, 3), np.float32), "pusher_pos": np.zeros((n, 2), np.float32),
        ...         "pusher_mask": np.zeros((n, 1, s, s), bool),
        ...         "push_index": np.repeat(np.arange(4, dtype=np.int32), 12),
        ...         "segment_start": np.arange(n) == 0}, {"spec": {"name": f"obj{oid}"}, "split": "seen"})
        >>> _ = write_manifest(root, {"shards": {f"{o:04d}": {"object_id": o} for o in (0, 1)}})
        >>> ds = EpisodicDataset(root, split="seen", clip_length=4, support_size=2, seed=0)
        >>> td = ds.sample(8)
        >>> td["query", "pixels"].shape, td["support", "pixels"].shape
        (torch.Size([8, 4, 3, 16, 16]), torch.Size([8, 2, 4, 3, 16, 16]))
        >>> int(td["dataset_size"][0])  # one 48-frame segment holds 12 clips of 4 frames
        12
        >>> batch = next(iter(ds.dataloader(num_workers=0)))
        >>> batch.batch_size
        torch.Size([8])

    Reference: paper §3 (support sets, 1/|D|), §4 (batches of one object).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        split: Literal["seen", "unseen", "all"] = "seen",
        clip_length: int = 12,
        support_size: int = 5,
        support_length: int | None = None,
        with_actions: bool = True,
        with_support_pose: bool = False,
        objects_per_batch: int = 1,
        pair_twins: bool = False,
        batch_size: int = 8,
        seed: int | None = None,
        device: torch.device | str | None = None,
        verify: bool = False,
        image_size: int | None = None,
        support_exclude: Literal["query", "video"] = "query",
        object_id_key: NestedKey = "object_id",
        dataset_size_key: NestedKey = "dataset_size",
        object_properties_key: NestedKey = "object_properties",
        look_alike_properties_key: NestedKey = "look_alike_properties",
        query_key: NestedKey = "query",
        support_key: NestedKey = "support",
        twin_index_key: NestedKey = "twin_index",
    ) -> None:
        super().__init__()
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if support_exclude not in ("query", "video"):
            raise ValueError(f"support_exclude must be 'query' or 'video', got {support_exclude!r}")
        self.support_exclude = support_exclude
        self.path = Path(path)
        self.split = split
        self.clip_length = as_int(clip_length, "clip_length", minimum=2)
        self.support_size = as_int(support_size, "support_size", minimum=0)
        self.support_length = (
            self.clip_length if support_length is None else as_int(support_length, "support_length", minimum=1)
        )
        self.objects_per_batch = as_int(objects_per_batch, "objects_per_batch", minimum=1)
        self.pair_twins = bool(pair_twins)
        if self.pair_twins and self.objects_per_batch % 2:
            raise ValueError(f"pair_twins=True draws look-alike pairs: objects_per_batch must be even, "
                             f"got {self.objects_per_batch}")
        self.batch_size = as_int(batch_size, "batch_size", minimum=1)
        self.with_actions = bool(with_actions)
        self.with_support_pose = bool(with_support_pose)
        self.device = None if device is None else torch.device(device)
        self.seed = seed
        self.object_id_key = object_id_key
        self.dataset_size_key = dataset_size_key
        self.object_properties_key, self.look_alike_properties_key = object_properties_key, look_alike_properties_key
        self.query_key = query_key
        self.support_key = support_key
        self.twin_index_key = twin_index_key
        self._rng = np.random.default_rng(seed)

        self._index_split(verify=verify, image_size=image_size)  # again by refresh() when the manifest changes
        logger.debug("opened %r", self)

    def _open_split(self, *, verify: bool) -> None:
        """Opens the split's shards: their metadata and segments (pixels stay on disk)."""
        split = self.split
        manifest = read_manifest(self.path)
        default_split = manifest.get("split") if manifest.get("split") in ("seen", "unseen") else None
        listed = sorted(int(k) for k in manifest.get("shards", {}))
        self._shards: OrderedDict[int, Shard] = OrderedDict()
        self._qstarts: dict[int, np.ndarray] = {}
        self._pid = os.getpid()
        self._meta: dict[int, dict] = {}
        self._segments: dict[int, np.ndarray] = {}
        self._video_runs: dict[int, np.ndarray] = {}
        image_sizes: dict[int, int] = {}
        action_dims: dict[int, int] = {}
        unsplit = []
        for oid in listed:
            shard = open_shard(self.path, oid)
            obj_split = shard.meta.get("split", default_split)
            if obj_split is None and split != "all":
                unsplit.append(oid)
                continue
            if split != "all" and obj_split != split:
                continue
            if verify:
                shard = open_shard(self.path, oid, verify=True)
            self._meta[oid] = shard.meta
            # Small per-frame index arrays are copied into RAM; pixels stay on disk.
            self._segments[oid] = segment_ids(np.asarray(shard.arrays["segment_start"], dtype=bool))
            if self.support_exclude == "video":
                self._video_runs[oid] = _runs(np.asarray(shard.arrays["push_index"]))
            image_sizes[oid] = shard.image_size
            action_dims[oid] = int(shard.arrays["action"].shape[-1])
        if unsplit:
            raise ValueError(
                f"{shard_dir(self.path, unsplit[0]) / 'meta.json'}: objects {unsplit} record no 'split' "
                f"(neither meta.json nor manifest.json); use split='all' or regenerate the dataset"
            )
        self.object_ids: list[int] = sorted(self._segments)
        if not self.object_ids:
            raise ValueError(f"{self.path}: no objects in split {split!r} (manifest lists {len(listed)} shards)")
        if len(set(image_sizes.values())) != 1:
            raise ValueError(f"{self.path}: objects have different image sizes {image_sizes}")
        if len(set(action_dims.values())) != 1:
            raise ValueError(f"{self.path}: objects have different action sizes {action_dims}")
        self.stored_image_size: int = next(iter(image_sizes.values()))
        self.action_dim: int = next(iter(action_dims.values()))

    def _set_sizes(self, image_size: int | None) -> None:
        """The served frame size (area-downsampled from the stored one) and the hidden properties' size."""
        self.image_size: int = self.stored_image_size
        if image_size is not None:
            size = as_int(image_size, "image_size", minimum=1)
            if size > self.stored_image_size or self.stored_image_size % size:
                raise ValueError(
                    f"image_size={size} must divide the stored frame size {self.stored_image_size} "
                    f"(frames are area-downsampled at load time; regenerate the dataset to go larger)"
                )
            self.image_size = size
        self.properties_dim, self._properties, self._look_alike = split_properties(
            self.object_ids, self._meta, where=str(self.path))
        """``P``, the length of ``"object_properties"`` (0: the specs give none and the key is absent)."""

    # ----------------------------------------------------------------------------------- properties

    @property
    def num_objects(self) -> int:
        """Number of objects in the split."""
        return len(self.object_ids)

    def spec(self, object_id: int) -> dict:
        """The object's spec, the plain dict of its ``meta.json`` (``ObjectSpec.from_dict`` builds one)."""
        return copy.deepcopy(self._meta[self._check_object(object_id)].get("spec", {}))

    def object_properties(self, object_id: int) -> np.ndarray:
        """The object's true hidden properties, float32 ``[P]`` (the oracle context)."""
        props = self._properties.get(self._check_object(object_id))
        if props is None:
            raise ValueError(f"{self.path}: object {object_id}'s spec records no hidden properties")
        return props.copy()

    def look_alike_properties(self, object_id: int) -> np.ndarray:
        """The mean hidden properties of the object's look-alike group in the split, float32 ``[P]``."""
        self.object_properties(object_id)  # the same checks
        return self._look_alike[int(object_id)].copy()

    def num_frames(self, object_id: int) -> int:
        """N, the number of frames of the object's shard."""
        return int(self._segments[self._check_object(object_id)][-1, 1])

    # ----------------------------------------------------------------------------------- sampling

    def _resolve_rng(self, generator: np.random.Generator | int | None) -> np.random.Generator:
        if generator is None:
            return self._rng
        if isinstance(generator, np.random.Generator):
            return generator
        return np.random.default_rng(as_int(generator, "generator", minimum=0))

    def sample(self, batch_size: int | None = None, *, generator: np.random.Generator | int | None = None) -> TensorDict:
        """Draws one batch: K objects, random query crops, disjoint support sets.

        Args:
            batch_size: B (default: the constructor's ``batch_size``); at least ``objects_per_batch``.
            generator: a numpy Generator, an int seed, or None for the dataset's own (seeded) generator.

        Returns:
            The batch TensorDict of the module docstring, batch size ``[B]``.
        """
        return self.load(*self.draw(batch_size, generator=generator))

    def draw(
        self, batch_size: int | None = None, *, generator: np.random.Generator | int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draws the clips of one batch without reading them (what :meth:`sample` loads).

        Args:
            batch_size: B (default: the constructor's ``batch_size``); at least ``objects_per_batch``.
            generator: a numpy Generator, an int seed, or None for the dataset's own (seeded) generator.

        Returns:
            ``(object_ids [B], query_starts [B], support_starts [B, M])``, int64, from the data the
            manifest lists now (:meth:`refresh`).
        """
        self.refresh()  # new pushes or shards written since the last draw (one os.stat)
        b = self.batch_size if batch_size is None else as_int(batch_size, "batch_size", minimum=1)
        k = self.objects_per_batch
        if b < k:
            raise ValueError(f"batch_size={b} is smaller than objects_per_batch={k}")
        rng = self._resolve_rng(generator)
        if self.pair_twins:
            oids, qs = draw_twin_queries(self._twin_pairs, self._query_starts, num_pairs=k // 2, batch_size=b, rng=rng)
        else:
            chosen = rng.choice(np.asarray(self.object_ids), size=k, replace=False)
            counts = [len(c) for c in np.array_split(np.arange(b), k)]
            oids = np.repeat(chosen, counts).astype(np.int64)
            qs = np.empty(b, np.int64)
            for i, oid in enumerate(oids):
                starts = self._query_starts(int(oid))
                qs[i] = starts[rng.integers(len(starts))]
        ss = np.empty((b, self.support_size), np.int64)
        for i, oid in enumerate(oids):
            ss[i] = self.support_for(int(oid), exclude=self._excluded(int(oid), int(qs[i])), generator=rng)
        return oids, qs, ss

    def _excluded(self, oid: int, start: int) -> tuple[int, int]:
        """The window a query at ``start`` keeps support clips out of (``support_exclude``)."""
        stop = start + self.clip_length
        return (start, stop) if self.support_exclude == "query" else self.video_span(oid, start, stop)

    def video_span(self, object_id: int, start: int, stop: int) -> tuple[int, int]:
        """``[begin, end)`` of the videos (runs of equal ``push_index``) that frames ``[start, stop)``
        touch; needs ``support_exclude="video"``."""
        runs = self._video_runs[self._check_object(object_id)]  # [R, 2] [begin, end) of equal push_index
        first = int(np.searchsorted(runs[:, 0], start, side="right")) - 1
        last = int(np.searchsorted(runs[:, 0], stop - 1, side="right")) - 1
        return int(runs[first, 0]), int(runs[last, 1])

    def __iter__(self) -> Iterator[TensorDict]:
        """Yields ``sample(batch_size)`` forever.

        In a DataLoader worker the generator is re-seeded per worker (from ``seed`` and the worker
        id, or from torch's per-worker seed when ``seed`` is None), so workers draw different batches
        and a seeded loader is reproducible. Use :meth:`dataloader` (or ``DataLoader(ds, batch_size=None,
        collate_fn=lambda b: b, num_workers=n)``).
        """
        info = get_worker_info()
        if info is not None:
            if self.seed is None:
                self._rng = np.random.default_rng(info.seed)
            else:
                self._rng = np.random.default_rng([int(self.seed), int(info.id)])
        while True:
            yield self.sample(self.batch_size)

    def dataloader(self, *, num_workers: int = 0, **kwargs: Any) -> torch.utils.data.DataLoader:
        """A torch DataLoader that yields this dataset's batches (``batch_size`` each), from workers.

        TensorDict batches need ``batch_size=None`` (the dataset batches itself) and a pass-through
        ``collate_fn`` (torch's default would take a TensorDict for a dict); both are set here.

        Args:
            num_workers: worker processes (0: sample in the calling process).
            **kwargs: other ``DataLoader`` arguments (``prefetch_factor``, ``persistent_workers``, ...).

        Returns:
            ``DataLoader(self, batch_size=None, collate_fn=identity, num_workers=num_workers, **kwargs)``.
        """
        return torch.utils.data.DataLoader(
            self, batch_size=None, collate_fn=_identity, num_workers=num_workers, **kwargs
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(path={str(self.path)!r}, split={self.split!r}, num_objects={self.num_objects}, "
            f"clip_length={self.clip_length}, support_size={self.support_size}, support_length={self.support_length}, "
            f"image_size={self.image_size}, objects_per_batch={self.objects_per_batch})"
        )


def _runs(values: np.ndarray) -> np.ndarray:
    """``[R, 2]`` ``[begin, end)`` of the runs of equal consecutive values."""
    cuts = np.flatnonzero(np.diff(values) != 0) + 1
    begins = np.concatenate([[0], cuts])
    return np.stack([begins, np.concatenate([cuts, [len(values)]])], axis=1).astype(np.int64)


def _identity(batch: TensorDict) -> TensorDict:
    return batch
