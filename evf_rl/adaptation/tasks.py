"""Tasks of meta-training: batch items grouped by object (:func:`task_indices`), an adaptation support
set disjoint from the task's queries (:func:`disjoint_task_support`), and the test-time rule a
meta-trained run records (:func:`finetune_rule`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

__all__ = ["disjoint_task_support", "finetune_rule", "task_indices"]


def disjoint_task_support(
    query_start: torch.Tensor, query_length: int, support_start: torch.Tensor, support_length: int
) -> tuple[int, torch.Tensor]:
    """Pick a task's adaptation support set that shares no frame with the task's query clips.

    Every item of an :class:`~evf_rl.data.EpisodicDataset` batch has a support set disjoint from its
    *own* query window, but the other items' queries (drawn independently) may overlap it. The
    candidate overlapping the fewest of the task's queries is chosen (the first on ties); the queries
    it still overlaps are to be left out of the outer loss, so the adaptation data and the evaluated
    queries never share a frame.

    Args:
        query_start: ``[n]`` first frames of the task's query clips (one object, one shard).
        query_length: frames per query clip.
        support_start: ``[n, M]`` first frames of each item's support clips.
        support_length: frames per support clip.

    Returns:
        ``(j, keep)``: the item whose support set to adapt on, and a ``[n]`` bool mask of the queries
        disjoint from it.

    Examples:
        >>> j, keep = disjoint_task_support(torch.tensor([0, 12]), 12, torch.tensor([[12, 36], [24, 48]]), 12)
        >>> j, keep.tolist()  # item 0's support [12, 24) overlaps item 1's query; item 1's overlaps none
        (1, [True, True])
    """
    q = query_start.reshape(-1, 1, 1)  # [n_q, 1, 1]
    sup = support_start.unsqueeze(0)  # [1, n_items, M]
    hits = ((q < sup + support_length) & (sup < q + query_length)).any(-1)  # [n_q, n_items]
    j = int(torch.argmin(hits.sum(0)))  # first minimum
    return j, ~hits[:, j]


def finetune_rule(meta: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """``finetune(steps=..., lr=...)`` repeating a meta-trained run's inner loop, from its config's ``"meta"``.

    Returns None when the run was not meta-trained, or when its inner loop was not finetune's Adam:
    runs saved before the inner loop was Adam record no ``"inner_optimizer"`` (they adapted with
    SGD); no test-time adaptation reproduces those.

    Examples:
        >>> finetune_rule({"algorithm": "fomaml", "inner_optimizer": "adam", "inner_steps": 5, "inner_lr": 1e-3})
        {'steps': 5, 'lr': 0.001}
        >>> finetune_rule({"algorithm": "fomaml", "inner_steps": 2, "inner_lr": 5.0}) is None
        True
    """
    meta = dict(meta or {})
    if meta.get("algorithm", "none") not in ("maml", "fomaml") or meta.get("inner_optimizer") != "adam":
        return None
    return {"steps": int(meta["inner_steps"]), "lr": float(meta["inner_lr"])}


def task_indices(object_id: torch.Tensor) -> list[torch.Tensor]:
    """Group batch items by task: one index tensor per distinct ``object_id``, in order of first appearance.

    Examples:
        >>> [t.tolist() for t in task_indices(torch.tensor([3, 3, 1, 1, 1]))]
        [[0, 1], [2, 3, 4]]
    """
    if object_id.ndim != 1:
        raise ValueError(f"object_id: expected shape [B], got {list(object_id.shape)}")
    ids = object_id.tolist()
    groups: dict[int, list[int]] = {}
    for i, oid in enumerate(ids):
        groups.setdefault(int(oid), []).append(i)
    return [torch.tensor(v, dtype=torch.long, device=object_id.device) for v in groups.values()]
