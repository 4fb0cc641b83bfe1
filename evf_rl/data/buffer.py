"""The shards as a TorchRL replay-buffer storage, and an episodic sampler over it.

TorchRL losses are fed from a replay buffer. Here the checksummed shards stay on disk, memory-mapped;
:class:`EpisodicStorage` exposes them to a :class:`~torchrl.data.TensorDictReplayBuffer` and
:class:`EpisodicSampler` draws what the set-level ELBO needs: a query clip and a support set of
other clips of the same object, disjoint from it::

    from torchrl.data import TensorDictReplayBuffer

    data = EpisodicDataset("data/omnipush-sim", split="seen", clip_length=10, support_size=3, support_length=10)
    buffer = TensorDictReplayBuffer(storage=EpisodicStorage(data), sampler=EpisodicSampler(seed=0),
                                    collate_fn=EpisodicStorage.collate, batch_size=8)
    batch = buffer.sample()   # the batch layout of evf_rl.data.episodic, plus "index" [8, 2 + M]

(``collate_fn``: the storage already returns a batched TensorDict; TorchRL picks a default collate
only for its own storage classes.)

An *index* of this storage is one row ``[object_id, query_start, support_start_1, ..., support_start_M]``
(int64): the storage reads those clips (:meth:`EpisodicDataset.load`), the sampler draws rows by the
rules of :meth:`EpisodicDataset.sample` (``objects_per_batch`` objects, uniform query crops, support
sets uniform among the disjoint ones). Its ``i``-th batch equals
``EpisodicDataset.sample(generator=np.random.default_rng([seed, i]))``: training draws the batch of
step ``i`` this way, so a resumed run continues the same sequence.

New experience goes into the shards: ``buffer.extend(data)`` with ``PushingEnv`` steps (an
``env.rollout(...)`` or a ``torchrl.collectors.Collector`` batch) appends each object's pushes to its
shard, or writes a new shard, atomically (:func:`evf_rl.data.write_rollouts`), and the next draw sees
them (:meth:`EpisodicDataset.refresh`; so does any process that samples the same directory)::

    for steps in collector:
        buffer.extend(steps)   # the pushes are on disk, the manifest committed
        batch = buffer.sample()

The returned indices are TorchRL's writer cursor, not clip rows: a push's place is its object's
shard. Until the data change, batches are drawn exactly as from a read-only storage; after a write
the frames that were there keep their indices.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from evf_rl.data.episodic import EpisodicDataset
from evf_rl.data.rollouts import write_rollouts
from evf_rl.envs.objects import ObjectSpec
from evf_rl.utils.io import atomic_write_text

__all__ = ["EpisodicSampler", "EpisodicStorage"]

_STATE_FILE = "sampler_state.json"


class EpisodicStorage(Storage):
    """A TorchRL storage over an :class:`EpisodicDataset`'s shards (see the module docstring).

    Reading draws clips of the dataset; writing (``set``, what ``ReplayBuffer.extend`` calls) stores
    ``PushingEnv`` steps in the dataset's shards with :func:`~evf_rl.data.write_rollouts`.

    Args:
        dataset: the dataset whose clips the storage serves (its clip lengths, frame size and
            optional keys shape the batches) and whose directory new pushes go to.
        catalogue, specs, split, seed, wait_s: how new pushes are stored, as in
            :func:`~evf_rl.data.write_rollouts` (default catalogue: the dataset's).
        rollout_keys: the env's keys for :func:`~evf_rl.data.write_rollouts` (``push_key``,
            ``pixels_key``, ...; defaults: ``PushingEnv``'s).
    """

    def __init__(self, dataset: EpisodicDataset, *, catalogue: str | None = None,
                 specs: Mapping[int, ObjectSpec | Mapping[str, Any]] | None = None,
                 split: Literal["seen", "unseen"] | None = None, seed: int | None = None, wait_s: float = 60.0,
                 rollout_keys: Mapping[str, Any] | None = None) -> None:
        if not isinstance(dataset, EpisodicDataset):
            raise TypeError(f"EpisodicStorage: expected an EpisodicDataset, got {type(dataset).__name__}")
        super().__init__(max_size=_frames(dataset))
        self.dataset = dataset
        self.write_options = dict(catalogue=catalogue, specs=specs, split=split, seed=seed, wait_s=wait_s,
                                  **(rollout_keys or {}))

    @staticmethod
    def collate(batch: TensorDict) -> TensorDict:
        """The buffer's ``collate_fn``: the storage's batch as it is."""
        return batch

    def get(self, index: Any) -> TensorDict:
        """The batch for index rows ``[B, 2 + M]`` (``[object_id, query_start, support_starts...]``)."""
        rows = torch.as_tensor(index, dtype=torch.int64)
        if rows.ndim != 2 or rows.shape[1] < 2:
            raise ValueError(f"EpisodicStorage.get: expected index rows [B, 2 + M] "
                             f"(object_id, query_start, support starts), got shape {list(rows.shape)}")
        rows = rows.cpu().numpy()
        support = rows[:, 2:] if rows.shape[1] > 2 else None
        return self.dataset.load(rows[:, 0], rows[:, 1], support)

    def set(self, cursor: Any, data: Any, *, set_cursor: bool = True) -> None:
        """Stores ``PushingEnv`` steps ``data`` in the dataset's shards (:func:`~evf_rl.data.write_rollouts`:
        appended to each object's shard or a new one, atomically); ``cursor`` is ignored.

        Raises:
            TypeError: ``data`` is no TensorDict of env steps.
        """
        if not isinstance(data, TensorDictBase):
            raise TypeError(f"EpisodicStorage.set: expected a TensorDict of PushingEnv steps (env.rollout or a "
                            f"collector batch), got {type(data).__name__}")
        write_rollouts(data, self.dataset.path, **self.write_options)
        self.dataset.refresh()
        self.max_size = _frames(self.dataset)

    def __len__(self) -> int:
        """Frames in the storage (every frame may start a clip of some length), as the manifest lists them now."""
        if self.dataset.refresh():
            self.max_size = _frames(self.dataset)
        return int(self.max_size)

    def contains(self, item: Any) -> bool:
        """Whether every index row names an object of the split and a query start inside its frames."""
        ids = {int(o) for o in self.dataset.object_ids}
        rows = torch.as_tensor(item, dtype=torch.int64).reshape(-1, torch.as_tensor(item).shape[-1]).tolist()
        return all(r[0] in ids and 0 <= r[1] < self.dataset.num_frames(r[0]) for r in rows)

    def state_dict(self) -> dict[str, Any]:
        return {}  # the shards on disk are the state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return None

    def _empty(self) -> None:
        raise RuntimeError("EpisodicStorage cannot be emptied: the shards on disk are the dataset's record")


def _frames(dataset: EpisodicDataset) -> int:
    return sum(dataset.num_frames(int(o)) for o in dataset.object_ids)


class EpisodicSampler(Sampler):
    """Draws index rows for :class:`EpisodicStorage`: a query clip and a disjoint support set per row.

    Rows follow :meth:`EpisodicDataset.draw`'s rules: ``objects_per_batch`` distinct objects per
    batch, a uniform query crop that never crosses a segment start, and a support set drawn
    uniformly among the sets of ``support_size`` pairwise disjoint clips of the same object that
    share no frame with the query. Batch ``i`` (counted from ``start``) is drawn with
    ``np.random.default_rng([seed, i])``, so batch ``i`` does not depend on the batches before it:
    a resumed run (``start=step``) draws what an uninterrupted one would have, which is how
    :func:`evf_rl.training.train` uses it.

    Args:
        seed: the sampler's seed (None: fresh entropy, recorded in :attr:`seed`).
        start: the index of the first batch.
    """

    def __init__(self, seed: int | None = None, *, start: int = 0) -> None:
        super().__init__()
        self.seed = int(np.random.SeedSequence().entropy % 2**63) if seed is None else int(seed)
        if self.seed < 0 or start < 0:
            raise ValueError(f"EpisodicSampler: seed and start must be >= 0, got seed={seed}, start={start}")
        self.start = self.step = int(start)

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        if not isinstance(storage, EpisodicStorage):
            raise TypeError(f"EpisodicSampler: expected an EpisodicStorage, got {type(storage).__name__}")
        rng = np.random.default_rng([self.seed, self.step])
        oids, queries, supports = storage.dataset.draw(batch_size, generator=rng)
        self.step += 1
        rows = np.concatenate([oids[:, None], queries[:, None], supports], axis=1).astype(np.int64)
        return torch.from_numpy(rows), {}

    def state_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "step": self.step}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.seed, self.step = int(state_dict["seed"]), int(state_dict["step"])

    def _empty(self) -> None:
        self.step = self.start

    def dumps(self, path: Any) -> None:
        """Writes :meth:`state_dict` to ``path/sampler_state.json`` (``ReplayBuffer.dumps`` calls it)."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path / _STATE_FILE, json.dumps(self.state_dict()))

    def loads(self, path: Any) -> None:
        """Restores the state written by :meth:`dumps`."""
        self.load_state_dict(json.loads((Path(path) / _STATE_FILE).read_text()))
