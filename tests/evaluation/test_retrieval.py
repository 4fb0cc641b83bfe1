"""Tests for evf_rl.evaluation.retrieval (nearest-neighbour retrieval of context embeddings)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from evf_rl.evaluation.retrieval import retrieval_scores


def clusters(num_objects=6, per_object=4, dim=8, spread=0.05, seed=0):
    g = torch.Generator().manual_seed(seed)
    centres = torch.randn(num_objects, dim, generator=g) * 3
    emb = centres.repeat_interleave(per_object, 0) + spread * torch.randn(num_objects * per_object, dim, generator=g)
    objs = torch.arange(num_objects).repeat_interleave(per_object)
    fams = [f"fam{o // 2}" for o in objs.tolist()]
    return emb, objs, fams


@pytest.mark.parametrize("metric", ["cosine", "euclidean"])
def test_separable_clusters_are_retrieved(metric):
    emb, objs, fams = clusters()
    s = retrieval_scores(emb, objs, fams, metric=metric)
    assert s["same_object"] == 1.0 and s["same_family"] == 1.0
    assert s["num_queries"] == 24 and s["num_excluded"] == 0
    assert s["chance_same_object"] == pytest.approx(3 / 23)
    assert s["chance_same_family"] == pytest.approx(7 / 23)


def test_noise_is_near_chance():
    rng = np.random.default_rng(1)
    n_obj, per = 25, 8
    emb = rng.normal(size=(n_obj * per, 16))
    objs = np.repeat(np.arange(n_obj), per)
    fams = [f"f{o % 5}" for o in objs]
    s = retrieval_scores(emb, objs, fams)
    assert s["chance_same_object"] == pytest.approx(7 / 199)
    assert s["same_object"] < 0.12  # chance ~0.035
    assert abs(s["same_family"] - s["chance_same_family"]) < 0.12  # chance ~0.196


def test_family_clusters_without_object_identity():
    # Embeddings know the family but not which object within it.
    rng = np.random.default_rng(2)
    fam_centres = rng.normal(size=(3, 8)) * 5
    objs = np.repeat(np.arange(12), 5)  # 4 objects per family
    fam_idx = objs // 4
    emb = fam_centres[fam_idx] + 0.1 * rng.normal(size=(60, 8))
    s = retrieval_scores(emb, objs, [str(f) for f in fam_idx], metric="euclidean")
    assert s["same_family"] == 1.0
    assert s["same_object"] < 0.5


def test_singletons_exclude_or_error():
    # 1-D layout: object 0 at 0.0 and 1.0, object 1 at 10.0 and 11.0, lone object 99 at -0.1.
    emb = torch.tensor([[0.0], [1.0], [10.0], [11.0], [-0.1]])
    objs = [0, 0, 1, 1, 99]
    fams = ["a", "a", "b", "b", "a"]
    s = retrieval_scores(emb, objs, fams, metric="euclidean")
    assert s["num_queries"] == 4 and s["num_excluded"] == 1
    # The singleton is no query but stays a distractor: it is the nearest neighbour of 0.0.
    assert s["same_object"] == pytest.approx(3 / 4)
    assert s["same_family"] == 1.0
    with pytest.raises(ValueError, match="single embedding.*99"):
        retrieval_scores(emb, objs, fams, singletons="error")


def test_degenerate_inputs():
    with pytest.raises(ValueError, match="N >= 2"):
        retrieval_scores(torch.zeros(1, 3), [0], ["a"])
    with pytest.raises(ValueError, match="no object has two"):
        retrieval_scores(torch.randn(3, 2), [0, 1, 2], ["a", "a", "a"])
    with pytest.raises(ValueError, match="one entry per embedding"):
        retrieval_scores(torch.randn(3, 2), [0, 0], ["a", "a", "a"])
    with pytest.raises(ValueError, match="non-zero"):
        retrieval_scores(torch.tensor([[0.0, 0.0], [1.0, 0.0]]), [0, 0], ["a", "a"])
    with pytest.raises(ValueError, match="non-finite"):
        retrieval_scores(torch.tensor([[float("nan"), 0.0], [1.0, 0.0]]), [0, 0], ["a", "a"])
    with pytest.raises(ValueError, match="more than one family"):
        retrieval_scores(torch.randn(2, 2), [0, 0], ["a", "b"])
    with pytest.raises(ValueError, match="metric"):
        retrieval_scores(torch.randn(2, 2), [0, 0], ["a", "a"], metric="l1")
