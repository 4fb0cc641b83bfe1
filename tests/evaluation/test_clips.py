"""Tests for evf_rl.evaluation.clips: the support set and the retrieval sets an evaluation draws per object.

(:func:`~evf_rl.evaluation.clips.select_clips`, :func:`~evf_rl.evaluation.clips.swap_partners` and
:func:`~evf_rl.evaluation.clips.spec_labels` are tested in test_prediction.py.)
"""

from __future__ import annotations

import numpy as np

from evf_rl.evaluation.clips import retrieval_sets, support_starts


def test_the_support_set_is_the_first_non_overlapping_clips(tiny_dataset):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=6, support_size=0)
    oid = ds.object_ids[0]
    assert support_starts(ds, oid, 3, 6).tolist() == [0, 6, 12]
    assert support_starts(ds, oid, 2, 10).tolist() == [0, 10]
    assert support_starts(ds, oid, 100, 6).tolist() == np.asarray(ds.clips(oid, 6)).tolist()  # as many as fit


def test_retrieval_sets_are_disjoint_seeded_and_as_many_as_fit(tiny_dataset):
    from evf_rl.data import EpisodicDataset

    ds = EpisodicDataset(tiny_dataset, split="all", clip_length=6, support_size=0)
    oid = ds.object_ids[0]
    clips = set(np.asarray(ds.clips(oid, 6)).tolist())  # the object's non-overlapping clips
    sets = retrieval_sets(ds, oid, size=2, length=6, num_sets=3, seed=0)
    assert sets.shape == (3, 2) and (np.diff(sets, axis=1) > 0).all()  # each set sorted
    assert len(set(sets.ravel().tolist())) == 6 and set(sets.ravel().tolist()) <= clips  # pairwise disjoint
    assert np.array_equal(sets, retrieval_sets(ds, oid, size=2, length=6, num_sets=3, seed=0))
    assert any(not np.array_equal(sets, retrieval_sets(ds, oid, size=2, length=6, num_sets=3, seed=s))
               for s in (1, 2, 3))
    many = retrieval_sets(ds, oid, size=2, length=6, num_sets=100, seed=0)
    assert many.shape == (len(clips) // 2, 2)
