"""Nearest-neighbour retrieval of context embeddings: do embeddings identify the object?

Dimension legend: ``N`` embeddings, ``D`` embedding size.

Each embedding comes from a support set of one object; several disjoint support sets of the same
object give several embeddings. For every *query* embedding we find its nearest other embedding
(itself excluded) and check whether it belongs to the same object, and to the same shape family.
An object with a single embedding cannot be retrieved: with ``singletons="exclude"`` (default) its
embedding is not used as a query but stays in the pool as a distractor; ``singletons="error"``
raises instead. The chance levels reported alongside are the expected scores of a neighbour drawn
uniformly from the other embeddings.

Reference: paper §4.3 / Fig. 6 (the experience embedding separates objects by their hidden
properties).
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Literal, Sequence

import numpy as np
import torch

__all__ = ["retrieval_scores"]


def _labels(x: Any, *, name: str, n: int) -> list:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().tolist()
    elif isinstance(x, np.ndarray):
        x = x.tolist()
    x = list(x)
    if len(x) != n:
        raise ValueError(f"{name} must have one entry per embedding ({n}), got {len(x)}")
    return x


def retrieval_scores(
    embeddings: torch.Tensor | np.ndarray,
    object_ids: Sequence[Any] | torch.Tensor | np.ndarray,
    families: Sequence[Any] | torch.Tensor | np.ndarray,
    *,
    metric: Literal["cosine", "euclidean"] = "cosine",
    singletons: Literal["exclude", "error"] = "exclude",
) -> dict[str, float | int]:
    """Leave-one-out nearest-neighbour retrieval accuracy of embeddings.

    Args:
        embeddings: ``[N, D]`` embeddings (e.g. context means), ``N >= 2``.
        object_ids: ``N`` object identifiers (ints or strings).
        families: ``N`` family labels (e.g. shape family names).
        metric: ``"cosine"`` (largest cosine similarity) or ``"euclidean"`` (smallest distance).
        singletons: what to do with objects that have a single embedding: ``"exclude"`` them
            from the queries (they remain candidates), or raise (``"error"``).

    Returns:
        A dict with ``"same_object"`` and ``"same_family"`` (fractions of queries whose nearest
        other embedding has the same object / family), ``"chance_same_object"`` and
        ``"chance_same_family"`` (the same fractions for a uniformly random other embedding),
        ``"num_queries"`` and ``"num_excluded"``.

    Raises:
        ValueError: wrong shapes, non-finite or (for cosine) zero embeddings, no object with two
            embeddings, or singletons with ``singletons="error"``.

    Examples:
        >>> e = torch.tensor([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.1, 0.9]])
        >>> s = retrieval_scores(e, [0, 0, 1, 1], ["box", "box", "box", "box"])
        >>> s["same_object"], s["same_family"]
        (1.0, 1.0)
    """
    x = torch.as_tensor(embeddings).detach().to(torch.float64).cpu()
    if x.dim() != 2 or x.shape[0] < 2:
        raise ValueError(f"embeddings must be [N, D] with N >= 2, got shape {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise ValueError("embeddings contain non-finite values")
    n = x.shape[0]
    objs = _labels(object_ids, name="object_ids", n=n)
    fams = _labels(families, name="families", n=n)
    if metric not in ("cosine", "euclidean"):
        raise ValueError(f"metric must be 'cosine' or 'euclidean', got {metric!r}")
    if singletons not in ("exclude", "error"):
        raise ValueError(f"singletons must be 'exclude' or 'error', got {singletons!r}")
    # An object's family must be unique, or "same family" is ill-defined.
    fam_of: dict[Any, Any] = {}
    for o, f in zip(objs, fams):
        if fam_of.setdefault(o, f) != f:
            raise ValueError(f"object {o!r} has more than one family ({fam_of[o]!r} and {f!r})")

    counts = Counter(objs)
    lonely = sorted({o for o, c in counts.items() if c < 2}, key=str)
    if lonely and singletons == "error":
        raise ValueError(
            f"objects with a single embedding cannot be retrieved: {lonely[:10]}"
            f"{' ...' if len(lonely) > 10 else ''} (pass singletons='exclude' to skip them as queries)"
        )
    queries = [i for i in range(n) if counts[objs[i]] >= 2]
    if not queries:
        raise ValueError("no object has two or more embeddings: nothing can be retrieved")

    if metric == "cosine":
        norms = x.norm(dim=1, keepdim=True)
        if (norms == 0).any():
            raise ValueError("cosine retrieval needs non-zero embeddings; some rows are all zero")
        u = x / norms
        score = u @ u.T  # higher is closer
    else:
        score = -torch.cdist(x, x)
    score.fill_diagonal_(-float("inf"))
    nearest = score.argmax(dim=1).tolist()

    fam_counts = Counter(fams)
    same_obj = sum(objs[nearest[i]] == objs[i] for i in queries)
    same_fam = sum(fams[nearest[i]] == fams[i] for i in queries)
    chance_obj = sum((counts[objs[i]] - 1) / (n - 1) for i in queries)
    chance_fam = sum((fam_counts[fams[i]] - 1) / (n - 1) for i in queries)
    q = len(queries)
    return {
        "same_object": same_obj / q,
        "same_family": same_fam / q,
        "chance_same_object": chance_obj / q,
        "chance_same_family": chance_fam / q,
        "num_queries": q,
        "num_excluded": n - q,
    }
